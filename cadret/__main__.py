import sys

from cadret.cli import main

sys.exit(main())
