"""§3.1 data preparation: raw files -> canonical streams (``ingest``), clock alignment (``align``), 20 Hz
resampling (``resample``), quality filters (``filters``), the streams' time base (``timebase``), the campaign's
aligned frame (``prepare``) and the paper's EKF (``fusion``, run on a campaign by ``fuse``)."""
