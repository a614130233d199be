"""Validation of the controller: randomised safety campaigns, faults, the per-tick checker.

The campaign (:mod:`safe_manip.validation.campaign`) is not part of the controller: it draws
random problems and faults, runs them in the closed loop and grades every tick with the true
wrench. ``safe-manip campaign`` runs it from the command line.
"""

from .campaign import (
    DYNAMIC_FAULTS,
    FAULTS,
    LIMIT_SLACK,
    CampaignFileError,
    CampaignReport,
    FailingSolver,
    FaultPlan,
    SafetyChecker,
    Trial,
    TrialOutcome,
    WrappedEstimator,
    closed_loop,
    load_report,
    random_trial,
    reachability,
    run_campaign,
    run_trial,
)

__all__ = [
    "DYNAMIC_FAULTS",
    "FAULTS",
    "LIMIT_SLACK",
    "CampaignFileError",
    "CampaignReport",
    "FailingSolver",
    "FaultPlan",
    "SafetyChecker",
    "Trial",
    "TrialOutcome",
    "WrappedEstimator",
    "closed_loop",
    "load_report",
    "random_trial",
    "reachability",
    "run_campaign",
    "run_trial",
]
