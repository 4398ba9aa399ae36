"""racebound: a validation service for game-theoretic motion planners.

Its five packages, each with one job (README, "Layout"), imported as ``racebound.NAME``:

- ``racebound.planners``: game maths on arrays (cost matrices, security policies, the
  vector-cost program); imports nothing of ours.
- ``racebound.sim``: the headless race; calls a planner through a small interface.
- ``racebound.server``: the validation service (sans-I/O core, websocket transport, store).
- ``racebound.sembas_client``: boundary exploration, and the bridge to the Rust SEMBAS.
- ``racebound.analysis``: grids, campaigns, explanations, reports and the CLI.

The folders stand at the repository's root (the design card's layout); pyproject.toml's
package-dir mapping installs them under this package, and the links beside this file
(``racebound/sim -> ../sim``, ...) give a checkout the same layout for tools that read
the tree rather than import it (mypy, editors) and for a run from the root.
This module imports nothing, so ``racebound --help`` stays quick.
"""
