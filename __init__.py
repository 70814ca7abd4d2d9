"""amr-tool: simulate, log and analyse differential-drive AMRs with free casters."""

__version__ = "0.1.0"
