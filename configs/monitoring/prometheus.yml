# Prometheus scrape config for pedigree's processes (docs/monitoring.md).
#
# Every long-lived process given `--metrics-addr` serves /metrics; given
# `--metrics-targets DIR` too, it writes DIR/<role>-<id>-<pid>.json, a
# file_sd target list, and removes it when it exits. Point `files` at that
# folder (paths here are relative to this file's folder; an absolute path
# is safer) and Prometheus finds every process of every job as it starts:
#
#   pedigree evolve configs/quickstart.toml \
#       --metrics-addr 127.0.0.1:9100-9199 --metrics-targets runs/prometheus
#   prometheus --config.file=configs/monitoring/prometheus.yml
#
# Each series carries pedigree_role (sim, expert, learner, launcher,
# worker, manager), pedigree_id and pedigree_job or pedigree_run.
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: pedigree
    file_sd_configs:
      - files: ["../../runs/prometheus/*.json"]
        refresh_interval: 5s
    # A process that exited leaves no target; one killed leaves its file
    # until the next of its role and id replaces it (it shows as down).
