"""DriveVer: command-line entry points; the work lives in the stage packages (scenes, scoring, ...)."""

__version__ = "0.1.0"
