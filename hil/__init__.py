"""The runtime: configuration, the control loop, sensing, safety, the log and the command line."""
