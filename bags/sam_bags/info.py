"""``python -m sam_bags.info BAG``, the form the READMEs give: runs :mod:`sam_bags.cli.info`."""

import sys

from sam_bags.cli.info import main

if __name__ == '__main__':
    sys.exit(main())
