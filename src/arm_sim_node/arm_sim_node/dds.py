"""The project's Fast DDS profile for large batch messages (ROS-free).

Every node's main() and the experiment driver call `use_project_profile()` before
rclpy.init(): with rmw_fastrtps_cpp (the default RMW) and no Fast DDS profile chosen by the
user, FASTRTPS_DEFAULT_PROFILES_FILE is pointed at fastdds_profile.xml (the built-in
transports, with an 8 MiB shared-memory segment). XCSF_ARM_DDS_PROFILE=udp selects
fastdds_udp_profile.xml instead (UDPv4 only, 4 MiB socket buffers: hosts that must not
share memory, e.g. network namespaces standing in for hosts). A user's own FASTRTPS_/
FASTDDS_DEFAULT_PROFILES_FILE or FASTDDS_BUILTIN_TRANSPORTS, another RMW, or
XCSF_ARM_DDS_PROFILE=0 leaves the environment as it is.
"""
from __future__ import annotations

import os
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
