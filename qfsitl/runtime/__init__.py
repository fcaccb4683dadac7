"""What the apps share (below them, so no app imports another): exit codes, command-line
options shared by several apps, progress display, CPU placement, free ports, result files,
and the apps' telemetry glue."""
