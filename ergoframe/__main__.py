"""`python -m ergoframe` is the `ergoframe` command."""
from ergoframe.cli import main

raise SystemExit(main())
