"""Exit status of every app (README, "Command line")."""

EXIT_OK = 0
EXIT_CHECK_FAILED = 1  # --check: a tolerance failed
EXIT_BAD_INPUT = 2  # mission file, options, ports, unreadable recording
EXIT_VEHICLE_LOST = 3  # vehicle not found or lost
EXIT_CLUSTER_FAILED = 4  # campaign: the Dask cluster failed (finished runs kept)
EXIT_INTERRUPTED = 130  # SIGINT / SIGTERM
