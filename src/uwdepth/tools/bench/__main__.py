"""`python -m uwdepth.tools.bench`: see the package's docstring."""

import sys

from uwdepth.tools.bench import main

sys.exit(main())
