"""`python -m rtctl`: the same as the `rtctl` command."""
import sys

from rtctl.cli.main import main

sys.exit(main())
