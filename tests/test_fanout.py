"""experiments.fanout: the same results in the same order in process and on a real local
Dask cluster."""
import numpy as np

from experiments.fanout import cluster, fan_out, n_workers


def _draw(seed):
    return float(np.random.default_rng(seed).normal())


def test_serial_and_local_cluster_agree():
    seeds = list(range(12))
    with cluster(workers=0) as none:
        assert none is None
        serial = fan_out(_draw, seeds, client=none)
    ticks = []
    with cluster(workers=2) as client:
        assert n_workers(client) == 2
        parallel = fan_out(_draw, seeds, client=client, progress=ticks.append)
    assert parallel == serial
    assert serial == [_draw(s) for s in seeds]
    assert len(ticks) == len(seeds)
