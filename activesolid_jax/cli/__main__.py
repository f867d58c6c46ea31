"""``python -m activesolid_jax.cli``: the ``activesolid`` command."""

from . import main

raise SystemExit(main())
