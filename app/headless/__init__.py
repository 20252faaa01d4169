"""A headless run:

- `command`: `ductbot headless` (and the gains and path files it reads);
- `assembly`: a run built from a Scenario — controller, plant, stability check, warm-up;
- `simulate`: running it (compiled, Python, or over the wire); `batch`: many variants in one
  compiled call (tuning's);
- `compare`: `--compare`, ARC and the baseline with and without d(t), at several rates;
- `outputs`: metrics.json, log.mcap, and the figures (`figures`);
- `report`: `ductbot report`, a run's cleaning report as one HTML file.
"""
