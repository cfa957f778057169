"""The embedded cluster's workers: warmed once per process, no statistical profiler in the task's way."""

from __future__ import annotations

import dask

from fleet import runner


def _warm_count() -> int:
    import fleet.task as task

    return getattr(task, "_h5_warm_calls", 0)


def _count_warm_ups() -> None:
    import fleet.task as task

    original = task.warm_up

    def counted() -> float:
        task._h5_warm_calls = getattr(task, "_h5_warm_calls", 0) + 1
        return original()

    runner.warm_up = counted  # what WarmPlant.setup calls, in this worker process


def _profiler_enabled() -> bool:
    return bool(dask.config.get("distributed.worker.profile.enabled"))


def test_embedded_workers_warm_once_and_run_without_the_profiler() -> None:
    client = runner.open_client(workers=1, dashboard=False)
    try:
        assert client.run(_profiler_enabled) == {w: False for w in client.scheduler_info()["workers"]}
        client.run(_count_warm_ups)
        for _ in range(2):  # run_study registers the plugin each time it is called on a client
            client.register_plugin(runner.WarmPlant(), name=runner.WarmPlant.name)
        counts = list(client.run(_warm_count).values())
        assert counts == [1], counts  # the second registration did not warm again
    finally:
        cluster = client.cluster
        client.close()
        cluster.close()
    assert _profiler_enabled()  # the setting was the embedded cluster's, not this process's
