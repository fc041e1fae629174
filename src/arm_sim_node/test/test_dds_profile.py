"""The project's Fast DDS profile: a valid profile file, selected only when the user has
not configured Fast DDS (arm_sim_node.dds)."""
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

from arm_sim_node import dds

NS = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_profile_file_enlarges_the_shared_memory_segment():
    root = ET.parse(dds.PROFILE).getroot()
    shm = [t for t in root.iterfind('.//p:transport_descriptor', NS)
           if t.findtext('p:type', namespaces=NS) == 'SHM']
    assert len(shm) == 1 and int(shm[0].findtext('p:segment_size', namespaces=NS)) >= 4 << 20
    part = root.find('.//p:participant', NS)
    assert part.get('is_default_profile') == 'true'
    used = [t.text for t in part.iterfind('.//p:userTransports/p:transport_id', NS)]
    kinds = {t.findtext('p:transport_id', namespaces=NS): t.findtext('p:type', namespaces=NS)
             for t in root.iterfind('.//p:transport_descriptor', NS)}
    assert sorted(kinds[u] for u in used) == ['SHM', 'UDPv4']   # same host and network


def test_selected_only_without_a_user_choice():
    env = {}
    assert dds.use_project_profile(env) == str(dds.PROFILE)
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(dds.PROFILE)
    assert dds.use_project_profile(env) == str(dds.PROFILE)          # idempotent
    for user in ({'FASTRTPS_DEFAULT_PROFILES_FILE': '/my/profile.xml'},
                 {'FASTDDS_DEFAULT_PROFILES_FILE': '/my/profile.xml'},
                 {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4'},
                 {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
                 {'XCSF_ARM_DDS_PROFILE': '0'}):
        env = dict(user)
        assert dds.use_project_profile(env) is None
        assert env == user                                           # left as it was


def test_rclpy_starts_with_the_profile(tmp_path):
    """A participant comes up with the profile selected, and Fast DDS parses it (a profile
    it cannot read is reported as an XMLPARSER error, then ignored)."""
    code = ("import os, rclpy; from arm_sim_node.dds import use_project_profile; "
            "assert use_project_profile(); rclpy.init(); n = rclpy.create_node('dds_check'); "
            "print('ok', os.environ['FASTRTPS_DEFAULT_PROFILES_FILE']); n.destroy_node(); "
            "rclpy.shutdown()")
    env = {k: v for k, v in os.environ.items() if k not in dds.USER_KEYS}
    out = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True, text=True,
                         timeout=60, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert f'ok {dds.PROFILE}' in out.stdout
    assert 'XMLPARSER' not in out.stderr and 'Error' not in out.stderr, out.stderr


def test_udp_profile_has_no_shared_memory_and_is_selected_on_request():
    root = ET.parse(dds.UDP_PROFILE).getroot()
    part = root.find('.//p:participant', NS)
    assert part.get('is_default_profile') == 'true'
    assert part.findtext('.//p:useBuiltinTransports', namespaces=NS) == 'false'
    kinds = {t.findtext('p:transport_id', namespaces=NS): t.findtext('p:type', namespaces=NS)
             for t in root.iterfind('.//p:transport_descriptor', NS)}
    used = [t.text for t in part.iterfind('.//p:userTransports/p:transport_id', NS)]
    assert [kinds[u] for u in used] == ['UDPv4']
    env = {'XCSF_ARM_DDS_PROFILE': 'udp'}
    assert dds.use_project_profile(env) == str(dds.UDP_PROFILE)
    env = {'XCSF_ARM_DDS_PROFILE': 'udp', 'FASTRTPS_DEFAULT_PROFILES_FILE': str(dds.PROFILE)}
    assert dds.use_project_profile(env) == str(dds.UDP_PROFILE)     # a child asks for UDP
    env = {'XCSF_ARM_DDS_PROFILE': 'udp', 'FASTDDS_BUILTIN_TRANSPORTS': 'SHM'}
    assert dds.use_project_profile(env) is None                      # the user's own choice


def test_dead_participants_segments_are_removed_live_and_young_ones_kept(tmp_path):
    import fcntl
    old = 1_000_000_000
    names = {'dead': 'fastrtps_0123456789abcdef', 'live': 'fastrtps_fedcba9876543210',
             'young': 'fastrtps_port7411'}
    for n in names.values():
        (tmp_path / n).write_bytes(b'segment')
        (tmp_path / f'{n}_el').write_bytes(b'')
    (tmp_path / 'sem.fastrtps_port7411_mutex').write_bytes(b'')
    (tmp_path / 'other_el').write_bytes(b'')
    for n in ('dead', 'live'):
        os.utime(tmp_path / f'{names[n]}_el', (old, old))
    held = os.open(tmp_path / f"{names['live']}_el", os.O_RDWR)
    fcntl.flock(held, fcntl.LOCK_EX)   # as a live participant holds it
    try:
        assert dds.clean_dead_segments(tmp_path) == 1
    finally:
        os.close(held)
    left = sorted(p.name for p in tmp_path.iterdir())
    assert names['dead'] not in left and f"{names['dead']}_el" not in left
    assert {names['live'], names['young'], 'sem.fastrtps_port7411_mutex', 'other_el'} <= set(left)
    assert dds.clean_dead_segments(tmp_path / 'missing') == 0
