"""ductbot's applications, one room each:

- `app.loop`: the control loop — one period, its commands, its reference and history, the
  runners that keep its rate (a thread or a process), the background compile, recording, the
  audit log;
- `app.headless`: a headless run — `ductbot headless`, building a run from a scenario, running it
  (compiled, Python, over the wire, batches), `--compare`, its outputs (metrics, MCAP, figures)
  and `ductbot report`;
- `app.robot`: the robot side — `ductbot robot` (the simulated robot, the agent), the loop on the
  robot (`onboard`), its cameras;
- `app.tune`: `ductbot tune`;
- `app.console`: `ductbot serve`, the operator console;
- `app.formats`: the files an operator writes — scenarios (TOML), paths (JSON);
- `app.bench`: `ductbot bench`;
- `cli`: the command line (`ductbot`), dispatching to the rooms; `link_options`: the Zenoh link's
  options and the `LinkSpec` they make; `processes`: priority and dying with the parent;
  `describe`: `ductbot describe`.
"""
