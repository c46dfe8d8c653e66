"""The latency profile of an onnx_dir (design.md section 7): per-stage timings, roofline, machine and verdict.

    drivever profile --onnx ONNX_DIR --out REPORT.md                  # stages/profile.py
    drivever profile --onnx NEW_DIR --compare OLD_DIR --out CMP.md    # two onnx_dirs interleaved
    python -m profiling.fusion ONNX_DIR [--precision int8]            # node counts after ORT's fusions

`profile.profile` times every stage (`stage_timers`) of every backend and writes a Markdown report with a plot;
`compare.compare` times two onnx_dirs interleaved; `roofline` holds the analytic MACs and the measured matmul
peak, `cpu` the CPU description, `synthetic_inputs` the camera JPEGs and candidates of the timed calls.
"""
