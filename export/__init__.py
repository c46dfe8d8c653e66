"""Torch checkpoint -> onnx_dir (three ONNX graphs + manifest.json): export/onnx_export.py, run by `drivever export`
(stages/export.py); the profiles it checks against: export/profiles.py."""
