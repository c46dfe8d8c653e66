"""Evaluation: planners x {original, with DriveVer}; `verify_command` runs the ONNX verifier over a split."""
