"""The analysis of a log, below the CLI: configuration, the estimator graph, the outputs.

    config = AnalysisConfig.from_options(only="ekf,com")    # or AnalysisConfig.from_toml(path)
    analysis = run(log, config)                              # results in memory
    write_outputs(analysis, out_dir)
    analysis = analyze_to_directory(log, out_dir, config)    # `amr-tool analyze`, streamed

`recording` (the rerun recording inputs) is not imported here: it is the only part that
needs rerun (through datasets/rerun_recording.py).
"""

from amr_tool.estimators.analysis.config import AnalysisConfig, EstimatorName
from amr_tool.estimators.analysis.outputs import analyze_to_directory, write_outputs
from amr_tool.estimators.analysis.pipeline import (
    METRICS_NAME,
    Analysis,
    log_run_summary,
    run,
    topic_rates_hz,
)

__all__ = [
    "METRICS_NAME",
    "Analysis",
    "AnalysisConfig",
    "EstimatorName",
    "analyze_to_directory",
    "log_run_summary",
    "run",
    "topic_rates_hz",
    "write_outputs",
]
