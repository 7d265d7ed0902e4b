"""DVC stage entry points (``python -m pipeline.stages.<stage>``): parse params and paths, call package functions."""
