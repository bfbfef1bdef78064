"""VDN (Sunehag et al., 2018): QMIX's additive sibling, as in EPyMARL and BenchMARL.

The team's Q-value is the sum of the seats' Q-values instead of QMIX's monotonic mixing of
them by the global state, so there are no mixer weights and no hypernetworks: the same
recurrent agents, episode replay, TD targets and exploration as QMIX
(``sb3_diffrew.algos.qmix``), with its ``VDNMixer``. Not in the paper (an algorithm beyond
it); the grid's QMIX is ``--algo qmix``. Its model files are QMIX's, and ``--format
qmix-agent`` exports its agent network.

This module is the whole of VDN in the toolkit: its registry entry, built from QMIX's.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from .qmix.qmix import QMIX, QMIX_ENTRY, build_qmix, qmix_defaults
from .registry import register

# QMIX's keywords that only its mixer reads (VDN's sum has no weights, reads no state)
MIXER_ONLY = ("mixer", "mixer_embed_dim", "hypernet_dim", "zero_state")


def vdn_defaults() -> dict[str, Any]:
    return {k: v for k, v in qmix_defaults().items() if k not in MIXER_ONLY}


def build_vdn(venv, hp: dict[str, Any], schedule: dict[str, Any], episode_steps: int, n_seats: int,
              seed: int, device: str) -> QMIX:
    return build_qmix(venv, {**hp, "mixer": "vdn"}, schedule, episode_steps, n_seats, seed, device)


register(replace(
    QMIX_ENTRY, name="vdn", defaults=vdn_defaults, build=build_vdn,
    # the learner stores the global state with each step (QMIX's buffer), though the sum reads none
    reads_state=True,
    choices={k: v for k, v in QMIX_ENTRY.choices.items() if k not in MIXER_ONLY},
    sources={k: v for k, v in QMIX_ENTRY.sources.items() if k not in MIXER_ONLY},
    profiles={}, paper_table=None, beside_paper=None,
    doc="VDN (Sunehag et al.): QMIX's agents with the seats' Q-values summed (not in the paper)"))
