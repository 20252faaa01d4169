"""`ductbot bench`: performance figures, each measured against a bare baseline in the same run.

Timing on a shared machine is noisy, so every timed figure is the median of several repeats and is
reported with a baseline measured in the same process a moment earlier; compare the ratios.
Goals are printed, never asserted.

- `figure`: a figure, its goal, the table;
- `model`: the dynamics and the plant period against bare Pinocchio, RK4 sub-step accuracy;
- `headless`: the paper scenario's real-time factor, a closed-loop step;
- `link`: the Zenoh round trip against a bare echo, the closed loop over the wire
  (`python -m app.bench.link` runs it alone);
- `start`: time to controls and to state on the wire, cold and warm; the engine swap;
- `placement`: where the loop runs (onboard, console, the agent), E-STOP latency, an outage;
- `faults`: faults with real processes (robot frozen, agent signalled, console killed, floods),
  judged from the stock robot's joint states (`python -m app.bench.faults` runs it alone);
- `camera`: a camera frame's time, the coverage grid's cost;
- `tune`: closed-loop steps a second of a batch of variants in one compiled call against one
  headless run (full: `ductbot tune`'s trials a minute with one and two workers, its size goal,
  CMA-ES against TPE);
- `live`: the console's loop with Chromium clients, plots applied in the browser, CPU, memory;
- `report`: `run_bench`, which runs them all and prints / writes the table.
"""
