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
