#!/usr/bin/env bash
# Install (or remove) the morphquad companion daemon on a Raspberry Pi OS / Debian host.
#
#   sudo deploy/install.sh                 install or update from this checkout
#   sudo deploy/install.sh --dry-run       print every step, change nothing
#   sudo deploy/install.sh --compiled      ... with the flight core compiled by mypyc (its step 5.5x faster;
#                                          needs gcc and python3-dev, and a few minutes on a Pi)
#   sudo deploy/install.sh --uninstall     remove the unit and /opt/morphquad; keep config, logs, user
#   sudo deploy/install.sh --uninstall --purge    ... and remove config, state, logs and the user too
#   deploy/install.sh --root /tmp/stage    install into a staging tree (no root needed, no useradd,
#                                          no systemctl): what the tests do
#
# What it installs (deploy/README.md explains each piece):
#   /opt/morphquad/venv                    a venv with this checkout pip-installed (mq-companion)
#   /opt/morphquad/shipped/*.toml          the config files as shipped by the last install (see below)
#   /opt/morphquad/README.md               deploy/README.md (the unit's Documentation=)
#   /etc/morphquad/companion.toml          from deploy/config/lab.toml
#   /etc/morphquad/vehicle.toml            from deploy/vehicle.toml
#   /etc/morphquad/gains.toml              from deploy/gains.toml
#   /etc/morphquad/zenoh/vehicle.json5     from deploy/zenoh/vehicle.json5 (certificates: deploy/ZENOH.md)
#   /etc/systemd/system/mq-companion.service
#   /var/lib/morphquad, /var/log/morphquad   owned by morphquad (systemd also makes them at
#                                          each start: StateDirectory=, LogsDirectory=)
#
# Config files are never overwritten once edited, the way dpkg treats conffiles: the copy
# shipped last time is kept under /opt/morphquad/shipped/. If /etc/morphquad/X still equals it,
# nobody edited X and the new version replaces it; if X was edited and the new version
# differs, the new version goes next to it as X.dist and the script says so.
#
# Running it twice changes nothing the second time (apart from reinstalling the package, so
# that `git pull && sudo deploy/install.sh` is also the way to update).
set -euo pipefail

readonly UNIT=mq-companion.service
readonly USER_NAME=morphquad

usage() {
    sed -n '2,10p' "$0" | sed 's/^# \{0,1\}//'
    cat <<'EOF'

Options:
  --root DIR     install under DIR instead of / (DESTDIR-style); skips useradd, chown and
                 systemctl. The venv made there runs from there: its scripts name DIR.
  --dry-run      print each step without doing it
  --uninstall    remove instead of install
  --purge        with --uninstall: also remove /etc/morphquad, /var/lib/morphquad,
                 /var/log/morphquad and the morphquad user
  --python PATH  interpreter for the venv (default: python3; needs Python >= 3.11)
  --compiled     compile the flight core with mypyc (companion/native.py lists the modules): the
                 same numbers, FlightCore.step 5.5x faster (make bench); needs gcc and the Python
                 headers (apt-get install gcc python3-dev); mypy is installed in the venv to build it
  -h, --help     this text
EOF
}

# ---------------------------------------------------------------------------------------------
# Options
root=/
dry_run=0
uninstall=0
purge=0
python=python3
compiled=0
while [ $# -gt 0 ]; do
    case "$1" in
        --root) [ $# -ge 2 ] || { echo "install.sh: --root needs a directory" >&2; exit 2; }; root=$2; shift 2 ;;
        --root=*) root=${1#--root=}; shift ;;
        --dry-run) dry_run=1; shift ;;
        --uninstall) uninstall=1; shift ;;
        --purge) purge=1; shift ;;
        --compiled) compiled=1; shift ;;
        --python) [ $# -ge 2 ] || { echo "install.sh: --python needs a path" >&2; exit 2; }; python=$2; shift 2 ;;
        --python=*) python=${1#--python=}; shift ;;
        -h|--help) usage; exit 0 ;;
        *) echo "install.sh: unknown option '$1' (try --help)" >&2; exit 2 ;;
    esac
done
if [ "$purge" = 1 ] && [ "$uninstall" = 0 ]; then
    echo "install.sh: --purge only goes with --uninstall" >&2
    exit 2
fi

# The checkout this script belongs to, whatever the caller's working directory.
src=$(cd "$(dirname "$0")/.." && pwd -P)
[ -f "$src/pyproject.toml" ] && [ -f "$src/deploy/systemd/$UNIT" ] || {
    echo "install.sh: $src does not look like a morphquad checkout" >&2; exit 1; }

# Every target path is "$root" + an absolute path; with --root / that is the real system.
root=${root%/}
if [ -n "$root" ]; then
    if [ "$dry_run" = 0 ]; then
        mkdir -p "$root"
    fi
    root=$(cd "$root" 2>/dev/null && pwd -P || echo "$root")
fi
staging=0
[ -n "$root" ] && staging=1

opt=$root/opt/morphquad
venv=$opt/venv
shipped=$opt/shipped
etc=$root/etc/morphquad
unit_dir=$root/etc/systemd/system

# ---------------------------------------------------------------------------------------------
# Helpers: every step is printed; --dry-run prints and stops there.
step() { printf '==> %s\n' "$*"; }
note() { printf '    %s\n' "$*"; }
run() {
    printf '    $ %s\n' "$*"
    if [ "$dry_run" = 0 ]; then
        "$@"
    fi
}

# systemd is running as PID 1 (sd_booted(3): this directory exists only then).
systemd_running() { [ -d /run/systemd/system ]; }

# ---------------------------------------------------------------------------------------------
# Preconditions
if [ "$staging" = 0 ] && [ "$dry_run" = 0 ] && [ "$(id -u)" != 0 ]; then
    echo "install.sh: run as root (sudo), or use --root DIR / --dry-run" >&2
    exit 1
fi
if [ "$dry_run" = 1 ]; then
    step "dry run: nothing below is done"
fi
if [ "$staging" = 1 ]; then
    step "working under $root (staging): the morphquad user, file ownership and systemctl are skipped"
fi

# ---------------------------------------------------------------------------------------------
do_uninstall() {
    step "stopping and disabling $UNIT"
    if [ "$staging" = 1 ]; then
        note "skipped: staging under $root"
    elif systemd_running; then
        run systemctl disable --now "$UNIT" || note "(it was not enabled or not running)"
    else
        note "skipped: systemd is not PID 1 here; if the daemon runs, stop it yourself"
    fi

    step "removing the unit $unit_dir/$UNIT"
    if [ -e "$unit_dir/$UNIT" ]; then
        run rm -f "$unit_dir/$UNIT"
        if [ "$staging" = 0 ] && systemd_running; then
            run systemctl daemon-reload
        fi
    else
        note "not installed"
    fi

    step "removing $opt (venv and shipped copies)"
    if [ -e "$opt" ]; then
        run rm -rf "$opt"
    else
        note "not installed"
    fi

    if [ "$purge" = 1 ]; then
        step "purging configuration, state and logs"
        for dir in "$etc" "$root/var/lib/morphquad" "$root/var/log/morphquad"; do
            if [ -e "$dir" ]; then run rm -rf "$dir"; else note "$dir: not there"; fi
        done
        step "removing the $USER_NAME user"
        if [ "$staging" = 1 ]; then
            note "skipped: staging under $root"
        elif getent passwd "$USER_NAME" >/dev/null; then
            run userdel "$USER_NAME"
        else
            note "no such user"
        fi
    else
        step "kept: $etc, $root/var/lib/morphquad, $root/var/log/morphquad and the $USER_NAME user"
        note "remove them with: $0 --uninstall --purge"
    fi
    step "uninstalled"
}

# ---------------------------------------------------------------------------------------------
ensure_user() {
    step "system user $USER_NAME in group dialout (serial ports)"
    if [ "$staging" = 1 ]; then
        note "skipped: staging under $root"
        return
    fi
    if ! getent group dialout >/dev/null; then
        run groupadd --system dialout
    fi
    if getent passwd "$USER_NAME" >/dev/null; then
        note "$USER_NAME exists"
        if id -nG "$USER_NAME" | tr ' ' '\n' | grep -qx dialout; then
            note "already in dialout"
        else
            run usermod -a -G dialout "$USER_NAME"
        fi
    else
        # A system account: no password, no login shell, no home to create (its state lives
        # in /var/lib/morphquad, which systemd makes), its own group for the config files.
        run useradd --system --user-group --groups dialout --home-dir /var/lib/morphquad \
            --no-create-home --shell /usr/sbin/nologin --comment "morphquad flight daemon" "$USER_NAME"
    fi
}

ensure_venv() {
    step "Python venv $venv with this checkout ($src)"
    if ! command -v "$python" >/dev/null; then
        echo "install.sh: $python not found (apt-get install python3 python3-venv)" >&2
        exit 1
    fi
    if ! "$python" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
        echo "install.sh: $python is $("$python" -V 2>&1); morphquad needs Python >= 3.11 (Raspberry Pi OS 12 'bookworm' has it)" >&2
        exit 1
    fi
    if ! "$python" -c 'import venv, ensurepip' 2>/dev/null; then
        echo "install.sh: $python cannot make venvs: apt-get install python3-venv" >&2
        exit 1
    fi
    if [ "$compiled" = 1 ]; then
        if ! command -v gcc >/dev/null || ! "$python" -c 'import os, sys, sysconfig; sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))'; then
            echo "install.sh: --compiled needs gcc and the Python headers: apt-get install gcc python3-dev" >&2
            exit 1
        fi
    fi
    if [ -x "$venv/bin/python" ]; then
        note "venv exists"
    else
        run mkdir -p "$opt"
        run "$python" -m venv "$venv"
    fi
    # Build from a copy of the checkout: setuptools builds in the source tree (build/,
    # *.egg-info), and root-owned leftovers in the user's checkout are a nuisance. The copy
    # leaves out what is not part of the distribution.
    # A plain install of a local directory always reinstalls it, so rerunning after a
    # `git pull` updates the code even when the version number did not change.
    # --compiled: the pure install first (it brings the dependencies, which mypy reads), then mypy
    # (mypyc) and setuptools in the venv, and the package again with setup.py compiling
    # companion/native.py's modules (MQ_COMPILE=1; no build isolation, so it builds with those).
    local pip_install=("$venv/bin/python" -m pip install --disable-pip-version-check --quiet)
    local compile=(env MQ_COMPILE=1 "${pip_install[@]}" --no-build-isolation --no-deps --force-reinstall)
    local build_tools=("mypy>=2.5,<3" "setuptools>=68" wheel types-PyYAML)
    if [ "$dry_run" = 1 ]; then
        note "would copy $src to a temporary folder, then:"
        run "${pip_install[@]}" "<copy of $src>"
        if [ "$compiled" = 1 ]; then
            run "${pip_install[@]}" "${build_tools[@]}"
            run "${compile[@]}" "<copy of $src>"
        fi
    else
        local build
        build=$(mktemp -d "${TMPDIR:-/tmp}/morphquad-build.XXXXXX")
        # shellcheck disable=SC2064  # expand now: $build is local to this function
        trap "rm -rf '$build'" EXIT
        note "copying the checkout to $build for the build"
        tar -C "$src" --exclude=./.git --exclude=./.venv --exclude=./build --exclude='*.egg-info' \
            --exclude=__pycache__ --exclude=./artifacts --exclude=./.pytest_cache --exclude=./.hypothesis \
            -cf - . | tar -C "$build" -xf -
        run "${pip_install[@]}" "$build"
        if [ "$compiled" = 1 ]; then
            run "${pip_install[@]}" "${build_tools[@]}"
            run "${compile[@]}" "$build"
        fi
        rm -rf "$build"
        trap - EXIT
        note "$("$venv/bin/python" -I -c 'from companion import native; print(native.describe())')"  # -I: not the checkout in the working directory
    fi
    if ! cmp -s "$src/deploy/README.md" "$opt/README.md"; then
        run install -m 0644 "$src/deploy/README.md" "$opt/README.md"
    fi
}

# install_config SOURCE NAME: /etc/morphquad/NAME from SOURCE, never clobbering an edit.
install_config() {
    local source=$1 name=$2
    local target=$etc/$name last=$shipped/$name
    local owner=()
    [ "$staging" = 0 ] && owner=(-o root -g "$USER_NAME")
    if [ ! -e "$target" ]; then
        note "$name: new"
        run install -m 0640 "${owner[@]}" "$source" "$target"
    elif cmp -s "$source" "$target"; then
        note "$name: up to date"
        if [ -e "$target.dist" ]; then
            note "$name.dist: no longer needed"
            run rm -f "$target.dist"
        fi
    elif [ -e "$last" ] && cmp -s "$last" "$target"; then
        note "$name: not edited since the last install; updating to the new version"
        run install -m 0640 "${owner[@]}" "$source" "$target"
    else
        note "$name: you edited it, keeping yours; the shipped version is $target.dist"
        note "        compare: diff -u $target $target.dist"
        run install -m 0640 "${owner[@]}" "$source" "$target.dist"
    fi
    # Remember what was shipped, to recognise an unedited file next time.
    if ! cmp -s "$source" "$last"; then
        run install -m 0644 "$source" "$last"
    fi
}

install_configs() {
    step "configuration in $etc"
    local owner_dir=()
    [ "$staging" = 0 ] && owner_dir=(-o root -g "$USER_NAME")
    if [ ! -d "$etc" ]; then
        if [ "$staging" = 0 ]; then
            run install -d -m 0750 -o root -g "$USER_NAME" "$etc"
        else
            run install -d -m 0750 "$etc"
        fi
    fi
    [ -d "$shipped" ] || run install -d -m 0755 "$shipped"
    install_config "$src/deploy/config/lab.toml" companion.toml
    install_config "$src/deploy/vehicle.toml" vehicle.toml
    install_config "$src/deploy/gains.toml" gains.toml
    [ -d "$etc/zenoh" ] || run install -d -m 0750 "${owner_dir[@]}" "$etc/zenoh"
    [ -d "$shipped/zenoh" ] || run install -d -m 0755 "$shipped/zenoh"
    install_config "$src/deploy/zenoh/vehicle.json5" zenoh/vehicle.json5
}

install_unit() {
    step "systemd unit $unit_dir/$UNIT"
    [ -d "$unit_dir" ] || run install -d -m 0755 "$unit_dir"
    if [ -e "$unit_dir/$UNIT" ] && cmp -s "$src/deploy/systemd/$UNIT" "$unit_dir/$UNIT"; then
        note "up to date"
    else
        # The unit is ours, not a conffile: local changes belong in a drop-in
        # (systemctl edit mq-companion), which this never touches.
        run install -m 0644 "$src/deploy/systemd/$UNIT" "$unit_dir/$UNIT"
    fi
    step "enabling $UNIT"
    if [ "$staging" = 1 ]; then
        note "skipped: staging under $root"
    elif systemd_running; then
        run systemctl daemon-reload
        run systemctl enable "$UNIT"
    else
        note "skipped: systemd is not PID 1 on this machine (a container or chroot?)."
        note "on the vehicle, run:  systemctl daemon-reload && systemctl enable --now $UNIT"
    fi
}

# A config that no longer matches the schema (an edited file after an update that renamed a
# key) should show up now, not as a daemon that fails to start. Only warns: the files are yours.
check_configs() {
    step "checking the configuration with the installed package"
    if [ "$dry_run" = 1 ]; then
        note "skipped in a dry run"
        return
    fi
    if "$venv/bin/python" - "$etc" <<'PY'
import sys
from pathlib import Path
from companion.config_file import ConfigError
from companion.control.gains import load_gains
from companion.daemon.config import load_daemon_config
from companion.vehicle import load_vehicle_params
etc = Path(sys.argv[1])
bad = 0
for name, load in (("companion.toml", load_daemon_config), ("vehicle.toml", load_vehicle_params), ("gains.toml", load_gains)):
    try:
        load(str(etc / name))
        print(f"    {name}: ok")
    except ConfigError as exc:
        print(f"    {exc}")
        bad += 1
sys.exit(1 if bad else 0)
PY
    then
        :
    else
        note "WARNING: fix the file(s) above before starting the daemon"
    fi
}

# systemd makes these at each start (StateDirectory=, LogsDirectory=); making them now lets
# `mq-companion --check` run as morphquad before the first start.
ensure_data_dirs() {
    step "state and log folders"
    local dir
    for dir in "$root/var/lib/morphquad" "$root/var/log/morphquad"; do
        if [ -d "$dir" ]; then
            note "$dir exists"
        elif [ "$staging" = 0 ]; then
            run install -d -m 0750 -o "$USER_NAME" -g "$USER_NAME" "$dir"
        else
            run install -d -m 0750 "$dir"
        fi
    done
}

do_install() {
    ensure_user
    ensure_venv
    install_configs
    check_configs
    ensure_data_dirs
    install_unit
    step "installed"
    note "edit $etc/*.toml (check with: $venv/bin/mq-companion --config $etc/companion.toml --check)"
    note "start:  systemctl start $UNIT   (already running? systemctl restart $UNIT runs the new code)"
    note "follow: journalctl -u ${UNIT%.service} -f"
}

if [ "$uninstall" = 1 ]; then
    do_uninstall
else
    do_install
fi
