"""One sweep chunk timed inside the task: in-process against a Dask LocalCluster 1×1 worker.

    python benchmarks/dask_chunk.py      # about 1 min

A chunk of 200 runs of S1 (120 s at 50 Hz, metrics only) is timed (wall and thread CPU)
inside the function that computes it, three times in this process and three times in a
worker of a LocalCluster on 127.0.0.1 (dashboard off), with Dask's defaults and with its
statistical profiler off. Transport (submit, pickling, rows back) is not in these times, so
any difference is the chunk computing slower inside the worker.
"""

import os
import time

from dask_scale import make_spec  # benchmarks/ is on sys.path when this file is run

from clustersync.sweep import run_chunk

SPEC = make_spec(400, 200, 120.0)

def timed(_=None):
    t, c = time.perf_counter(), time.thread_time()
    run_chunk(SPEC, 0)
    return time.perf_counter() - t, time.thread_time() - c, os.getpid()

def main():
    import dask
    from dask.distributed import Client, LocalCluster
    run_chunk(make_spec(20, 10, 2.0), 0)
    ip = [timed() for _ in range(3)]
    print("in-process: wall/CPU s", [f"{w:.2f}/{c:.2f}" for w, c, _ in ip], flush=True)
    for label, cfg in [("default", {}),
                       ("no profiler", {"distributed.worker.profile.enabled": False}),
                       ]:
        with dask.config.set(cfg):
            cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address=None,
                                   worker_dashboard_address=None)
            assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
            with Client(cluster) as client:
                client.submit(run_chunk, make_spec(20, 10, 2.0), 0, pure=False).result()
                r = [client.submit(timed, i, pure=False).result() for i in range(3)]
            cluster.close()
        print(f"dask 1×1, {label}: wall/CPU s", [f"{w:.2f}/{c:.2f}" for w, c, _ in r], flush=True)

if __name__ == "__main__":
    main()
