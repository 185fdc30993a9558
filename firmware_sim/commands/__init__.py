"""`rtctl sim`, `rtctl demo`, `rtctl sweep`: subcommands the simulator registers with rtctl
(entry points ``rtctl.commands`` in pyproject.toml); rtctl itself knows nothing of them."""
