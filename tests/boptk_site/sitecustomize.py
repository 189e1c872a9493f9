"""For the Python processes that bop_toolkit's scripts start themselves (tests/boptk.py puts this folder on
their PYTHONPATH): install the ``multilog`` dataset_params entry before the script runs."""

import boptk

boptk.install_entry()
