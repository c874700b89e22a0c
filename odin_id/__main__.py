import sys

from odin_id.cli.main import main

sys.exit(main())
