"""INT8 calibration of an onnx_dir (design.md sections 5-6).

    drivever calibrate --onnx ONNX_DIR --data DIR --split S [--method minmax|percentile|entropy --samples K]
    drivever calibrate --onnx ONNX_DIR --out CALIBRATED_DIR ...    # a calibrated copy; ONNX_DIR stays as it is

`calibration.calibrate.calibrate` writes `*.int8.onnx` next to the FP32 graphs, lists them in the manifest
(`Verifier(onnx_dir, precision="int8")`) and writes an accuracy report against FP32. The latency profile is
profiling/.
"""
