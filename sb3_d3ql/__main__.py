"""``python -m sb3_d3ql``: the ``sb3-d3ql`` command (:func:`sb3_d3ql.cli.main`)."""

import sys

from sb3_d3ql.cli import main

if __name__ == "__main__":
    sys.exit(main())
