"""Writing a matplotlib figure: to a temporary file renamed into place (lighthouse.files), as
every output of the project is written, and closed so that a long study holds no figures."""
from __future__ import annotations

from pathlib import Path

from lighthouse.files import atomic_path


def save_figure(fig, path, dpi: int = 110) -> Path:
    """fig -> PNG at path (atomically); closes the figure; returns the path."""
    import matplotlib.pyplot as plt

    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    return path
