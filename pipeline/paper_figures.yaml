# The figures printed in the paper (Zhou et al., "HAARN: A Deep Neural Network-Based Intelligent Control Method
# for High-Altitude Adaptability of Heavy-Load UAV Power Systems", Sensors 2026, 26, 389), measured on the
# authors' hardware. One home: every report that quotes the paper reads this file through pipeline/paper.py
# (evaluation.md, quantization.md, plant.md, the quality reports, reports/metrics/mcu.json, docs/results.md).
# Keep the types: a value written 15.0 is printed "15.0", 4800 is printed "4800" in the side-by-side tables.

# §5, Tables 1-4: per controller (this pipeline's controller names), the figure keys of evaluate.json. The paper's
# HAARN of Tables 1-3 is its 7-input network as printed: this pipeline's `haarn_paper` row, not the 5-input `haarn`
# redesign (`haarn_fp32`/`haarn_int8`). Table 4 is the paper's FP32 vs INT8 of that same 7-input network; no INT8 of
# haarn_paper is built here, so its figures stay keyed to the FP32/INT8 pair of `haarn` and the reports say so.
tables:
  table1:        # hover at 4000 m
    pid: {thrust_loss_pct: 15.0, avg_speed_rpm: 4800, avg_current_a: 12.5, response_time_ms: 150}
    lookup: {thrust_loss_pct: 9.8, avg_speed_rpm: 5100, avg_current_a: 14.2, response_time_ms: 100}
    haarn_paper: {thrust_loss_pct: 2.5, avg_speed_rpm: 5050, avg_current_a: 13.0, response_time_ms: 40}
  table2:        # step to 80 % of maximum thrust at 4000 m
    pid: {overshoot_pct: 18.0, settling_time_s: 1.5, rise_time_s: 0.6}
    lookup: {overshoot_pct: 10.0, settling_time_s: 1.2, rise_time_s: 0.5}
    haarn_paper: {overshoot_pct: 3.5, settling_time_s: 0.6, rise_time_s: 0.3}
  table3:        # 30 min maximum-load hover at 4500 m, 5 °C, 90 °C threshold
    pid: {motor_temp_peak_c: 98, time_to_protection_min: 15.5, temp_rise_rate_c_per_min: 5.9}
    lookup: {motor_temp_peak_c: 88, time_to_protection_min: 25.0, temp_rise_rate_c_per_min: 3.3}
    haarn_paper: {motor_temp_peak_c: 81, time_to_protection_min: 30.0, temp_rise_rate_c_per_min: 2.5}
  table4:        # FP32 vs INT8 on the flight controller
    haarn_fp32: {thrust_loss_pct: 2.4, ete_g_per_w: 9.2, response_time_ms: 38, overshoot_pct: 3.4,
                 motor_temp_peak_c: 80, inference_ms_median: 35}
    haarn_int8: {thrust_loss_pct: 2.5, ete_g_per_w: 9.1, response_time_ms: 40, overshoot_pct: 3.5,
                 motor_temp_peak_c: 81, inference_ms_median: 7}

# Fig. 6 and §5: HAARN's ETE gain at 4000 m.
ete_gain_4000m_pct: {vs_pid: 15.2, vs_lookup: 8.3}

# Table 4 and §3.5: the model on the flight controller.
model:
  size_fp32_mb: 1.2
  size_int8_mb: 0.3
  ram_kb: 28
  flash_kb: 48
  mcu_inference_ms: [8, 10]      # §3.5, on the Cortex-M7 at mcu_clock_mhz
  mcu_clock_mhz: 400             # §3.5

# §5 (fusion): H_fusion's RMSE against GPS alone.
fusion_rmse_vs_gps_pct: -68
fusion_rmse_alt_m: 4000

# §2.1: "thrust loss typically exceeds 35 % at 4000 m".
thrust_loss_4000m_pct: 35

# §4: the data set.
dataset: {samples: 12000, train: 10000, val_test: 2000}

# Figures the paper's text gives beside (and against) its tables.
text:
  control_rate_hz: 20                                   # §3.5
  steady_current_4000m_a: [150, 180]                    # §5.2.2
  settling_time_s: {pid: 1.3, lookup: 1.0, haarn_paper: 0.5}   # §5.2.3 (PID, lookup), §5.2.2 (HAARN)
  rise_time_s: {lookup: 0.3}                            # §5.2.3
  pid_shutdown_min: 10                                  # §5.2.4 "shutting down at 10 min"
  haarn_stable_temp_c: 80                               # §5.2.4 "stabilizes at 80 °C"
  sampling_hz: 50                                       # §4.1.3 "collected synchronously at 50 Hz"
  resample_hz: 20                                       # §3.2
