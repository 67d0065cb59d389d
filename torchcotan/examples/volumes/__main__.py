"""``python -m torchcotan.examples.volumes tetrahedralize|picture ...``"""

from .cli import main

raise SystemExit(main())
