"""python export/to_onnx.py --checkpoint V.pt --out ONNX_DIR [--profile paper|edge|tiny]
python export/to_onnx.py --random-weights --profile paper|edge|tiny --out ONNX_DIR [--seed S]   (profile first)

Kept for the commands written before `drivever export` (stages/export.py): the script hands its process over to
`python -m drivever.cli export ARGS` (the same flags, output and exit status). It imports nothing, so export/, a
library folder, still imports no command line.
"""
import os
import sys

if __name__ == "__main__":
    os.execv(sys.executable, [sys.executable, "-m", "drivever.cli", "export", *sys.argv[1:]])
