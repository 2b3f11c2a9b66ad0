import sys

from mrta.runtime.cli import main

sys.exit(main())
