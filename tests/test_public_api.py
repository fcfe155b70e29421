"""The public names are pinned: adding or removing one is a deliberate change."""

from __future__ import annotations

import introspect

EXPECTED = {
    "NAVIGATION_LABELS", "NOMARK", "SCAN_VARIABLES", "BagTopics", "BehaviourModel", "Config",
    "ConfigError", "ConvergenceWarning", "DataWarning", "EvaluationResult", "EvidenceMap",
    "Explanation", "FeatureExtractor", "FeatureField", "FeatureSpec", "HMMParams", "InputError",
    "IntrospectError", "IntrospectWarning", "KohonenMap", "LabelSet", "Ladders", "ModelError",
    "ModelFileError", "NotFittedError", "StateSpace", "Trajectories", "Trajectory",
    "__version__", "baum_welch", "build_state_space", "decode", "evaluate", "is_bag",
    "load_config", "load_logs", "load_model", "navigation_spec", "posteriors", "read_bag",
    "save_model", "score", "select_peaks", "summarise_scan", "trajectories_from_frame",
    "write_logs", "Belief", "FleetBeliefs", "FleetMonitor", "Monitor", "NoveltyReference",
    "novelty_reference", "FailureHazard", "HazardField", "HazardSpec", "LabelCount", "StallTimer",
    "load_hazard", "model_digest", "navigation_hazard_spec", "save_hazard",
}  # fmt: skip


def test_all_is_pinned() -> None:
    assert set(introspect.__all__) == EXPECTED
    assert len(introspect.__all__) == len(EXPECTED)


def test_every_public_name_exists() -> None:
    for name in introspect.__all__:
        assert hasattr(introspect, name), name
