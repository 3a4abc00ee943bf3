"""Unit conversion factors, written once (names say what over what)."""

from __future__ import annotations

US_PER_S = 1_000_000
MS_PER_S = 1000.0
US_PER_MS = 1000
CM_PER_M = 100.0
