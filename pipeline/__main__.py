"""``python -m pipeline`` is the ``haarn`` command."""
from .cli import main

raise SystemExit(main())
