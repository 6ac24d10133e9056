"""Learning robot task-planning primitives with LSTMs: the swap-cubes reference implementation.

The package layout and its one-way dependencies are described in docs/architecture.md.
"""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
