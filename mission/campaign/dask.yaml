# dask.distributed settings for campaign workers: flights are long, single-threaded, CPU-bound Python tasks.
# Each line was measured with bench/bench_campaign.py style runs on the 2-core machine (2026-12-16): with
# distributed's defaults a flight costs ~35 % more CPU in a worker than in a bare process pool; with these, the
# same. The runner applies this file to its LocalCluster; for `dask worker` on a cluster, point DASK_CONFIG at
# this folder (docs/campaigns.md).
distributed:
  admin:
    system-monitor:
      interval: 5000ms   # default 500 ms
      gil:
        enabled: false   # default: a thread that takes the GIL every 1 ms to measure contention
    tick:
      interval: 1000ms   # default 20 ms: the event loop's blocked-loop check
  worker:
    profile:
      enabled: false     # default: the task thread's stack sampled every 10 ms
    memory:
      monitor-interval: 1000ms   # default 100 ms: the worker's RSS read every 100 ms
  nanny:
    pre-spawn-environ:   # one BLAS thread per flight; the default also sets MALLOC_TRIM_THRESHOLD_=65536 (~25 % slower)
      OMP_NUM_THREADS: 1
      MKL_NUM_THREADS: 1
      OPENBLAS_NUM_THREADS: 1
