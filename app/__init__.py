"""The console (`app.console`), the control loop and its runners, headless runs, the robot side
(`robot_node`, `onboard`), tuning, the benchmarks (`app.bench`) and the command line (`cli`)."""
