"""The DDS environment of the processes we start (robust_adaptive_control/domain.py)."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from robust_adaptive_control import domain

NS = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def _seconds(element: ET.Element) -> float:
    return int(element.find('f:sec', NS).text) + int(element.find('f:nanosec', NS).text) * 1e-9


def test_environment_is_localhost_on_the_domain_with_the_profile():
    env = domain.domain_environment(42, {'PATH': '/usr/bin'})
    assert env['ROS_DOMAIN_ID'] == '42' and env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert env[domain.PROFILES_ENV] == str(domain.discovery_profile())
    assert env['PATH'] == '/usr/bin'


def test_a_profile_of_the_user_or_another_middleware_is_left_alone():
    mine = domain.domain_environment(7, {domain.PROFILES_ENV: '/home/me/fastdds.xml'})
    assert mine[domain.PROFILES_ENV] == '/home/me/fastdds.xml'
    other = domain.domain_environment(7, {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'})
    assert domain.PROFILES_ENV not in other


def test_profile_sets_quick_discovery_and_heartbeats_as_documented():
    root = ET.parse(domain.discovery_profile()).getroot()
    (participant,) = root.findall('f:participant', NS)
    assert participant.get('is_default_profile') == 'true'
    announcements = participant.find('f:rtps/f:builtin/f:discovery_config/'
                                     'f:initialAnnouncements', NS)
    assert int(announcements.find('f:count', NS).text) == 40
    assert _seconds(announcements.find('f:period', NS)) == 0.1
    (writer,) = root.findall('f:data_writer', NS)
    assert writer.get('is_default_profile') == 'true'
    assert _seconds(writer.find('f:times/f:heartbeatPeriod', NS)) == 0.1
    # Nothing else: history, reliability and durability stay what each publisher's QoS says.
    assert [child.tag.split('}')[1] for child in writer] == ['times']
    assert [child.tag.split('}')[1] for child in writer.find('f:times', NS)] == [
        'heartbeatPeriod']
