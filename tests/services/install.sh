#!/usr/bin/env bash
# The real services the suite's integration tests start on loopback (a single-node SLURM with
# accounting, PostgreSQL for the tracking server): the test command's set-up installs them when they
# are missing. They are the suite's, not the product's: `make install` does not install them.
# A package that cannot be installed is reported here; its tests then skip, naming it.
set -uo pipefail
need=()
command -v slurmctld >/dev/null || need+=(slurmctld slurmd slurm-client munge)
command -v slurmdbd >/dev/null || need+=(slurmdbd)
command -v mariadbd >/dev/null || need+=(mariadb-server)
ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || need+=(postgresql)
[ ${#need[@]} -eq 0 ] && exit 0
echo "installing the test services: ${need[*]}"
export DEBIAN_FRONTEND=noninteractive
{ apt-get update -qq && apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null; } \
  || echo "could not install ${need[*]}: the tests that need them will be skipped" >&2
exit 0
