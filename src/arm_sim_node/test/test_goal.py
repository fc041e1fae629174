"""The goal de-duplication of arm_sim_node.goal (ROS-free part)."""
from geometry_msgs.msg import PointStamped

from arm_sim_node.goal import GoalDeduplicator, goal_key


def _goal(x, sec=0):
    m = PointStamped()
    m.header.stamp.sec, m.point.x, m.point.y = sec, x, 0.4
    return m


def test_a_sample_passes_once_and_another_publish_of_the_same_goal_passes_again():
    d = GoalDeduplicator(memory=4)
    first = {'source_timestamp': 10, 'publication_sequence_number': 1}
    again = {'source_timestamp': 20, 'publication_sequence_number': 2}
    assert d.first(goal_key(_goal(0.1), first))
    assert not d.first(goal_key(_goal(0.1), first))       # the same sample, other reader
    assert d.first(goal_key(_goal(0.1), again))           # a new publish of the same point
    assert d.first(goal_key(_goal(0.2), first)) and d.duplicates == 1
    for k in range(5):                                    # bounded memory
        d.first(goal_key(_goal(1.0 + k), first))
    assert len(d.seen) == 4 and d.first(goal_key(_goal(0.1), first))
    nan = goal_key(_goal(float('nan')), again)          # a bad goal is rejected once, too
    assert d.first(nan) and not d.first(goal_key(_goal(float('nan')), again))
