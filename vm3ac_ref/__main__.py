"""``python -m vm3ac_ref``: the ``vm3ac`` command line (:mod:`vm3ac_ref.cli`)."""

import sys

from vm3ac_ref.cli import main

sys.exit(main())
