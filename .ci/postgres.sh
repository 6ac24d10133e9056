#!/usr/bin/env bash
# A PostgreSQL cluster on this machine, as root (for the tracking-server tests): Debian's postgresql, with a role
# `swap` (password `swap`) that may create databases, each server under test making its own.
# `bash .ci/postgres.sh start|stop`; the tests find it through SWAP_TEST_POSTGRES (set by .ci/run).
set -euo pipefail
action=${1:-start}
if ! command -v pg_ctlcluster >/dev/null; then
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null
fi
version=$(ls /usr/lib/postgresql | sort -V | tail -1)
if [ "$action" = stop ]; then
  pg_ctlcluster "$version" main stop >/dev/null 2>&1 || true
  exit 0
fi
pg_lsclusters -h | grep -q "^$version main" || pg_createcluster "$version" main >/dev/null
pg_ctlcluster "$version" main start >/dev/null 2>&1 || pg_lsclusters -h | grep -q "^$version main .* online"
for _ in $(seq 60); do su postgres -c "psql -tAc 'SELECT 1'" >/dev/null 2>&1 && break; sleep 0.5; done
su postgres -c "psql -tAc \"SELECT 1 FROM pg_roles WHERE rolname = 'swap'\"" | grep -q 1 \
  || su postgres -c "psql -qc \"CREATE ROLE swap LOGIN CREATEDB PASSWORD 'swap'\""
echo "postgresql on 127.0.0.1:5432 (PostgreSQL $version), role swap"
