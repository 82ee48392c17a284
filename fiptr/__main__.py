import sys

from fiptr.cli import main

sys.exit(main())
