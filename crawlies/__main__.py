import sys

from crawlies.cli import main

sys.exit(main())
