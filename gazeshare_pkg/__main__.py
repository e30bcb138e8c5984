"""``python -m gazeshare``: the same command line as ``gazeshare``."""

import sys

try:
    from gazeshare.cli.main import main
except KeyboardInterrupt:  # Ctrl-C while Python still loads the command line: nothing ran
    _verb = sys.argv[1] if len(sys.argv) > 1 and not sys.argv[1].startswith("-") else ""
    print(f"gazeshare{' ' + _verb if _verb else ''}: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
