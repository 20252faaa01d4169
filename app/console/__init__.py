"""`ductbot serve`: the operator console (viser).

- `server`: `serve`, the command — the server first, then the console on it;
- `console`: `Console`, the scene and the panels composed, and the display thread;
- `scene`: the duct, the robot from its URDF, the trails;
- `status`: the status panel (what the console is doing, the loop, the engine, the link);
- one module per folder: `run_panel` (Start, Pause, Reset, E-STOP, Re-arm), `controller_panel`,
  `sketch_panel`, `teleop_panel`, `gains_panel`, `plots`.

The control loop it drives is `app.runner`.
"""
