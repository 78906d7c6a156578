import sys

from gtrac_id.cli import main

sys.exit(main())
