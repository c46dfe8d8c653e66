"""The scene browser of a benchmark run: a static site (`drivever browse`, written by the benchmark by default)."""
