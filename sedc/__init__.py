"""sedc: SEDC (Sample-Efficient Diffusion-based Control), as published and as the toolkit's
best configuration, its ablations and the diffusion peers.

>>> import dynamics, sedc
>>> system = dynamics.make("kuramoto")
>>> model = sedc.SEDC(system, preset="cpu", seed=0).fit(system.dataset(2000, seed=0))
>>> plan = model.plan(*system.tasks(50, seed=0))
>>> paper = sedc.from_name("sedc-paper", system)            # the published method
>>> model = sedc.from_name("sedc-paper+inverse+guidance", system)   # with two of the toolkit's additions

Every method by its command-line name (`names`, `from_name`; `sedc.methods` documents each):
``sedc`` and ``sedc-paper``, ``sedc-paper+<addition>+…`` (`ADDITIONS`), the ablations
``sedc-no-dsd``, ``sedc-no-dmd``, ``sedc-no-gsf``, ``sedc-linear``, the peers ``decision-diffuser``,
``diffuser``, ``adaptdiffuser``, ``rdm``, ``diffphycon`` as the seed paper ran them and with the
toolkit's planner (``…-toolkit``), and ``<method>-cl`` (closed-loop execution) for any method
with an inverse model.

Modules: `sedc.model` (the controller), `sedc.training`, `sedc.gsf`, `sedc.actuation` (the
structure read from the data), `sedc.consistency`, `sedc.execution`, `sedc.guidance`,
`sedc.diffusion`, `sedc.denoiser`, `sedc.unet`, `sedc.inverse`, `sedc.persistence`, and the
peers `sedc.rdm`, `sedc.diffphycon`.
"""

from __future__ import annotations

from .actuation import ActuationStructure
from .config import PRESETS, SYSTEM_BUDGETS, SEDCConfig, field_names, make_config
from .denoiser import DMDDenoiser, SingleDenoiser, dmd_width
from .diffphycon import DiffPhyCon, DiffPhyConConfig, prior_weight_schedule
from .diffusion import Schedule, p_sample_loop
from .guidance import AcceleratedDescent, LimitedMemoryBFGS
from .inverse import FieldInverseDynamics, InverseDynamics, field_features, pair_features, transition_features
from .methods import (ADDITIONS, METHODS, PAPER_GUIDANCE_SCALES, PEERS, count_parameters, from_name, is_name,
                      match_parameters, names, paper_guidance_scale, paper_overrides)
from .model import SEDC
from .rdm import RDM, RDMConfig
from .unet import TemporalUNet

__all__ = [
    "ADDITIONS", "AcceleratedDescent", "ActuationStructure", "DMDDenoiser", "DiffPhyCon", "DiffPhyConConfig",
    "FieldInverseDynamics", "InverseDynamics", "LimitedMemoryBFGS", "METHODS", "PAPER_GUIDANCE_SCALES", "PEERS", "PRESETS", "RDM",
    "RDMConfig", "SEDC", "SEDCConfig", "SYSTEM_BUDGETS", "Schedule", "SingleDenoiser", "TemporalUNet", "count_parameters", "dmd_width",
    "field_features", "field_names", "from_name", "is_name", "make_config", "match_parameters", "names",
    "p_sample_loop", "pair_features", "paper_guidance_scale", "paper_overrides", "prior_weight_schedule",
    "transition_features",
]
