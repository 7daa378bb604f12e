"""``python -m geo_transfer.data fetch|check|prepare``: see :mod:`geo_transfer.data.commands.main`."""

from geo_transfer.data.commands.main import main

raise SystemExit(main())
