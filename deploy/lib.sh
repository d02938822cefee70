# Sourced by deploy/run-local and bench/*: starting and stopping an axis's processes the same
# way everywhere. Needs B, the directory of the built binaries.

with_axis() { # axis file [sed args...] -> the config file on stdout, for that axis
  local axis=$1 file=$2; shift 2
  sed -e "s/^axis = .*/axis = \"$axis\"/" "$@" "$file"
}

wait_daemon() { # axis: until its daemon answers (10 s at most), so the plant side finds the
  # command channel the daemon creates
  for _ in $(seq 100); do "$B/tuner-client" --axis "$1" status >/dev/null 2>&1 && break; sleep 0.1; done
}

enable_axis() { # axis: retried for 5 s, until the daemon has the plant's samples
  for _ in $(seq 50); do "$B/tuner-client" --axis "$1" enable 2>/dev/null && break; sleep 0.1; done
}

wait_exit() { # pid: until it has exited (5 s at most)
  for _ in $(seq 50); do kill -0 "$1" 2>/dev/null || break; sleep 0.1; done
}
