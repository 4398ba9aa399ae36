# racebound's Dask workers on SLURM, as dask-jobqueue configuration (dask-jobqueue 0.9):
# copy it to ~/.config/dask/jobqueue.yaml (or put its directory in $DASK_CONFIG), then
# `SLURMCluster(queue=..., account=...)` starts racebound workers (docs/cluster.md, "SLURM").
# Every key can also be given to SLURMCluster(...) as an argument (dashes as underscores).
jobqueue:
  slurm:
    name: racebound-worker
    # One job: 8 cores, 8 single-threaded worker processes, one race slot each
    # (a worker thread hands its races to one race process, racebound.server.runners.dask_preload).
    cores: 8
    processes: 8
    memory: 16GiB               # for the whole job: 2 GiB per worker process
    walltime: "04:00:00"
    # A worker that cannot reach the scheduler for this long exits (and its job ends).
    death-timeout: 120
    # racebound preloaded: race processes warmed (kernels loaded), version and model
    # fingerprint published for the driver's check.
    worker-extra-args: ["--preload", "racebound.server.runners.dask_preload"]
    # Site settings (uncomment and adapt):
    # queue: compute
    # account: my-project
    # interface: ib0            # the network the scheduler and workers share
    # local-directory: $TMPDIR  # node-local scratch for Dask's spill files
    # job-script-prologue: ["source ~/racebound/venv/bin/activate"]
    # job-extra-directives: ["--exclusive"]
