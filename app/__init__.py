"""The console, the control loop and the command line."""
