# Sweep cells as a Slurm job array (hydra-submitit-launcher; pip install -e ".[cluster]").
# `hydra/launcher=slurm` is the plugin's submitit_slurm with this project's defaults; override any
# of them on the command line, e.g. hydra.launcher.partition=cpu hydra.launcher.array_parallelism=30.
# Every field of the plugin's submitit_slurm (qos, account, constraint, setup, ...) is accepted
# (docs/cluster.md). `hydra/launcher=submitit_slurm` gives the plugin's own defaults instead.
defaults:
  - submitit_slurm

partition: null          # sbatch --partition; null: the cluster's default partition
timeout_min: 60          # sbatch --time, per cell; a cell past it is killed (the collector lists it as failed)
cpus_per_task: 2         # a cell trains on one torch thread (threads=1); k-means may use a second core
mem_gb: 8                # per cell; 56k-frame cells need more (docs/cluster.md)
tasks_per_node: 1
nodes: 1
array_parallelism: 32    # cells of the job array running at once (sbatch --array=0-N%32)
max_num_timeout: 0       # no resubmission after a time-out: a cell does not resume from a checkpoint
