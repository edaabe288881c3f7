"""``python -m driveline_rt`` is the ``driveline-rt`` command."""

from .cli import main

raise SystemExit(main())
