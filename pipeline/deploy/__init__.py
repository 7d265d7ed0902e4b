"""Deployment on the flight controller (the paper's §3.5 and §5.4): INT8 post-training quantization
(``quantize``), the integer-only reference (``int8_reference``), the C emitter (``codegen/``), the MLflow pyfunc
of the INT8 model (``int8_pyfunc``) and the Cortex-M builds run in QEMU (``mcu``, ``make mcu``)."""
