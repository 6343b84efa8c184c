"""``python -m rcq``: the ``rcq`` command (:func:`rcq.cli.main`)."""

from rcq.cli import main

raise SystemExit(main())
