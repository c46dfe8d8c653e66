"""INT8 calibration of an onnx_dir and the latency profile (design.md sections 5-7).

    drivever calibrate --onnx ONNX_DIR --data DIR --split S [--method minmax|percentile|entropy --samples K]
    drivever profile --onnx ONNX_DIR --out REPORT.md

`calibration.calibrate.calibrate` writes `*.int8.onnx` next to the FP32 graphs, lists them in the manifest
(`Verifier(onnx_dir, precision="int8")`) and writes an accuracy report against FP32; `calibration.profile`
times every stage and writes a Markdown report with a plot.
"""
