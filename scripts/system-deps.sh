#!/usr/bin/env bash
# Install the system programs the test suite drives for real, when they are missing:
#   chromium    Debian's headless browser, for the dashboard tests (Playwright drives it)
#   postgresql  the server binaries; the tests start their own throw-away cluster on loopback
# Sourced by test.sh. Installing needs root or password-less sudo; without either it says
# what is missing (and the tests that need it fail with the same message).

sdre_apt_install() {
  local apt
  if [ "$(id -u)" -eq 0 ]; then
    apt=(apt-get)
  elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
    apt=(sudo -n apt-get)
  else
    echo "sdre-tune: the tests need Debian's $*; install them as root (apt-get install $*)" >&2
    return 0
  fi
  echo "sdre-tune: installing $* (Debian packages) for the tests" >&2
  # A fresh machine may have no package lists yet: update once if the install fails.
  DEBIAN_FRONTEND=noninteractive "${apt[@]}" install -y -q "$@" >/dev/null \
    || { DEBIAN_FRONTEND=noninteractive "${apt[@]}" update -q >/dev/null \
         && DEBIAN_FRONTEND=noninteractive "${apt[@]}" install -y -q "$@" >/dev/null; }
}

sdre_missing=()
[ -x "${SDRE_TUNE_CHROMIUM:-/usr/bin/chromium}" ] || sdre_missing+=(chromium)
compgen -G "/usr/lib/postgresql/*/bin/initdb" >/dev/null || command -v initdb >/dev/null \
  || sdre_missing+=(postgresql)
if [ "${#sdre_missing[@]}" -gt 0 ]; then
  sdre_apt_install "${sdre_missing[@]}"
fi
