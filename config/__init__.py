"""The shipped configuration, installed as the package ``rtctl_config`` (pyproject.toml maps
it to this folder): robot, controller, trajectories, terrain, scenarios, sweeps, atrv2.dbc.
Found with importlib.resources by ``rtctl.resources``; nothing here is code."""
