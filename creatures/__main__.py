"""``python -m crawlies.creatures --write`` regenerates the shipped built-in creature files."""

from crawlies.creatures.shipped import main

raise SystemExit(main())
