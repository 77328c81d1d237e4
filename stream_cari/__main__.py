"""``python -m stream_cari`` runs the command-line interface."""

from stream_cari.cli import main

raise SystemExit(main())
