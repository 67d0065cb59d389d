"""``python -m torchcotan.examples.classify train|evaluate ...``"""

from .cli import main

raise SystemExit(main())
