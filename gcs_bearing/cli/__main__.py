"""``python -m gcs_bearing.cli``: the same command line as ``gcs-bearing``."""

from gcs_bearing.cli import main

main()
