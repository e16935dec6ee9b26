import sys

from aimm.cli import main

sys.exit(main())
