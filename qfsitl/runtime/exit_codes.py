"""Exit status of every app (docs/cli.md, "Command line")."""

EXIT_OK = 0
EXIT_CHECK_FAILED = 1  # --check: a tolerance failed
EXIT_BAD_INPUT = 2  # mission file, options, ports, unreadable recording
EXIT_VEHICLE_LOST = 3  # vehicle not found or lost
EXIT_MODE_LOST = 4  # offboard: the vehicle left OFFBOARD mid-mission (ground station, failsafe)
EXIT_CLUSTER_FAILED = 5  # campaign: the Dask cluster failed (finished runs kept)
EXIT_INTERRUPTED = 130  # SIGINT / SIGTERM
