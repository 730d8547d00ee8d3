"""The one vismem logger. The library logs; only the CLI configures handlers."""

from __future__ import annotations

import logging

logger = logging.getLogger("vismem")
