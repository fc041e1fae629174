"""The project's Fast DDS profile for large batch messages (ROS-free).

Every node's main() and the experiment driver call `use_project_profile()` before
rclpy.init(): with rmw_fastrtps_cpp (the default RMW) and no Fast DDS profile chosen by the
user, FASTRTPS_DEFAULT_PROFILES_FILE is pointed at fastdds_profile.xml (the built-in
transports, with an 8 MiB shared-memory segment). XCSF_ARM_DDS_PROFILE=udp selects
fastdds_udp_profile.xml instead (UDPv4 only, 4 MiB socket buffers: hosts that must not
share memory, e.g. network namespaces standing in for hosts). A user's own FASTRTPS_/
FASTDDS_DEFAULT_PROFILES_FILE or FASTDDS_BUILTIN_TRANSPORTS, another RMW, or
XCSF_ARM_DDS_PROFILE=0 leaves the environment as it is.

`clean_dead_segments()` removes the shared-memory files of Fast DDS participants that died
without cleaning up (SIGKILL: the fault tests, a killed experiment): each segment and port
has a `<name>_el` file its live owner holds an exclusive flock on.
"""
from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path
from typing import MutableMapping

PROFILE = Path(__file__).with_name('fastdds_profile.xml')
UDP_PROFILE = Path(__file__).with_name('fastdds_udp_profile.xml')
USER_KEYS = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE',
             'FASTDDS_BUILTIN_TRANSPORTS')


def use_project_profile(environ: MutableMapping[str, str] = os.environ) -> str | None:
    """Select the project's profile in environ unless the user configured Fast DDS;
    returns the profile path when it was selected (or already is), else None."""
    choice = environ.get('XCSF_ARM_DDS_PROFILE', '')
    profile = UDP_PROFILE if choice == 'udp' else PROFILE
    if environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') == str(profile):
        return str(profile)
    if environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') in (str(PROFILE), str(UDP_PROFILE)):
        del environ['FASTRTPS_DEFAULT_PROFILES_FILE']   # the other project profile: switch
    if (environ.get('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp') != 'rmw_fastrtps_cpp'
            or choice == '0' or any(environ.get(k) for k in USER_KEYS)
            or not profile.is_file()):
        return None
    environ['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    return str(profile)


def clean_dead_segments(root: str | os.PathLike = '/dev/shm', min_age_s: float = 60.0) -> int:
    """Remove Fast DDS's files under root whose owner is gone: `fastrtps_<name>` with its
    `fastrtps_<name>_el` lock file (and a port's `sem.fastrtps_<name>_mutex`) where the lock
    can be taken and the lock file is older than min_age_s (a starting process creates its
    files, then locks them at once). Returns the number of names removed."""
    root, removed = Path(root), 0
    try:
        locks = [p for p in root.iterdir() if p.name.startswith('fastrtps_') and p.name.endswith('_el')]
    except OSError:
        return 0
    now = time.time()
    for el in locks:
        try:
            if now - el.stat().st_mtime < min_age_s:
                continue
            fd = os.open(el, os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:   # held: its participant is alive
            os.close(fd)
            continue
        name = el.name[:-len('_el')]
        for p in (root / name, root / f'sem.{name}_mutex', el):
            try:
                p.unlink()
            except OSError:
                pass
        os.close(fd)
        removed += 1
    return removed
