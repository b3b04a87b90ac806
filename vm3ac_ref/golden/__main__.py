"""``python -m vm3ac_ref.golden export|compare ...``: the same as ``vm3ac golden ...``."""

import sys

from vm3ac_ref.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["golden", *sys.argv[1:]]))
