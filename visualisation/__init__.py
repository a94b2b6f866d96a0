"""Pictures of a run: rerun recordings, USD stages, matplotlib figures."""
