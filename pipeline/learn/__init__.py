"""§3.3-3.4: the training set split by session (``dataset``), HAARN (``model``) and its training (``train``)."""
