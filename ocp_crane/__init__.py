"""ocp_crane: the deep-sea crane plant as one symbolic CasADi model.

Parameters (:class:`CraneParams`), cantilever modes (:class:`CantileverModes`), the
symbolic model (:class:`CraneModel`), its linearization (:class:`LinearizedModel`) and
the compiled plant stepper (:class:`Plant`), and the optimal-control problem
(:class:`TrackingOcp`) apart from its transcription (:class:`MultipleShooting`,
:func:`transcribe`). This package never imports torch.
"""

from .codegen import cache_dir, compile_function
from .model import MEASUREMENT_LABELS, OUTPUT_LABELS, CraneModel, LinearizedModel
from .modes import CantileverModes, cantilever_roots
from .ocp import (MultipleShooting, OcpSolution, OcpSolver, OcpWeights, SolverOptions, TrackingOcp,
                  transcribe)
from .params import MODEL_VARIANTS, CraneParams
from .plant import Plant, SimulationDiverged, Sinusoid, StateEnvelope, forcing_vector, substeps_for

__all__ = [
    "CraneParams", "MODEL_VARIANTS", "CantileverModes", "cantilever_roots", "CraneModel",
    "LinearizedModel", "OUTPUT_LABELS", "MEASUREMENT_LABELS", "Plant", "Sinusoid",
    "StateEnvelope", "forcing_vector", "substeps_for", "SimulationDiverged", "compile_function", "cache_dir",
    "OcpWeights", "TrackingOcp", "MultipleShooting", "SolverOptions", "OcpSolver", "OcpSolution",
    "transcribe",
]
__version__ = "0.1.0"
