"""What is simulated, resolved and checked before anything runs: scenarios, controllers' specs,
campaigns and their plans, and the files that describe them (study, tuned-gains)."""

from .campaign import DEFAULT_METRICS, INFORMATION_SETTINGS, MAX_DRAWS, Campaign, check_metrics, latin_hypercube
from .claims import BOOTSTRAP_METHODS, MAX_RESAMPLES, PAPER_CLAIMS, Claim, ClaimResult
from .config import canonical_json, config_hash
from .disturbances import DISTURBANCES, Disturbance
from .envelope import DEFAULT_ENVELOPE, ValidityEnvelope
from .gainsfile import GainsFileError, load_gains_file, write_gains_file
from .plan import Chunk, memory_estimate
from .references import Quintic, Reference, Step, TargetSwitching, parse_reference
from .realism import DAMPING_RATIOS, SAMPLED_DATA, Actuation
from .scenarios import (HEADLINE_PAIRS, HEADLINE_SCENARIOS, MAX_PERIODS, PAPER_CONDITIONS, SCENARIOS, Scenario,
                        get_scenario, with_damping)
from .settings import (EXECUTOR_KINDS, MAX_WORKERS, ExecutorSettings, StatisticsSettings, bootstrap_from_table,
                       default_output, executor_from_table)
from .specs import UNCERTAIN_PARAMETERS, ControllerSpec, ParameterRange, controller_spec, run_seed
from .studyfile import Study, StudyFileError, load_study_file, parse_study_file
from .tomlfile import LIMITS, Checker, TomlFileError, as_toml, first_line, read_regular, read_toml, stays_inside
from .waves import WaveLoad

__all__ = ["Campaign", "DEFAULT_METRICS", "INFORMATION_SETTINGS", "MAX_DRAWS", "MAX_PERIODS", "check_metrics", "latin_hypercube", "Claim", "ClaimResult", "PAPER_CLAIMS",
           "BOOTSTRAP_METHODS", "MAX_RESAMPLES", "config_hash", "canonical_json",
           "Disturbance", "DISTURBANCES", "ValidityEnvelope", "DEFAULT_ENVELOPE", "GainsFileError", "load_gains_file",
           "write_gains_file", "Chunk", "memory_estimate", "Reference", "Step", "Quintic", "TargetSwitching",
           "parse_reference", "Scenario", "SCENARIOS", "PAPER_CONDITIONS", "get_scenario", "HEADLINE_SCENARIOS",
           "HEADLINE_PAIRS", "with_damping", "Actuation", "SAMPLED_DATA", "DAMPING_RATIOS", "WaveLoad",
           "ExecutorSettings",
           "StatisticsSettings", "EXECUTOR_KINDS", "MAX_WORKERS", "executor_from_table", "bootstrap_from_table", "default_output", "ControllerSpec", "ParameterRange", "controller_spec", "run_seed",
           "UNCERTAIN_PARAMETERS", "Study", "StudyFileError", "load_study_file", "parse_study_file", "TomlFileError", "LIMITS", "read_toml", "read_regular",
           "Checker", "as_toml", "first_line", "stays_inside"]
