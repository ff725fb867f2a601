"""
QoS profiles shared by the nodes (the choices are explained in docs/simulator.md).

One place for them, so the simulator, the controller and the trajectory node cannot drift apart
on a topic they share.
"""

from rclpy.qos import DurabilityPolicy
from rclpy.qos import HistoryPolicy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy

# QoS (docs/simulator.md explains the choices). Reliable everywhere: the lockstep handshake and
# the recorder want every state; keep_last never blocks the writer.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# The controller's reader of joint_states keeps only the newest state: in realtime a state that
# waited behind another one is already history (the plant moved on), so a backlog is never
# answered; in lockstep only one state is in flight at a time anyway.
NEWEST_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
# The state and answer publishers keep a deeper history than a subscriber needs: a reliable
# keep-last writer discards samples a slow reader has not acknowledged once its history is full,
# so a recorder that stalls for 30 ms (measured in the demo's lockstep runs on 2 CPUs, 1300
# steps/s) lost 41 states with depth 10; with depth 1000, two test suites at once on 2 CPUs made
# it lose 19 consecutive controller answers of a lockstep run. 4000 = the recorder's reader depth
# (4 s at 1 kHz, 3 s of a lockstep run); the memory is about 1 MB per writer.
STATE_PUBLISHER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=4000,
                                 reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.VOLATILE)
# Depth 1: only the newest command may ever be applied; a backlog is never replayed.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
# rclpy's time source subscribes best effort, depth 1: compatible with a reliable writer; the
# writer keeps 400 for the recorder (4 s at the demo's 100 Hz /clock; with 100, two test suites
# at once made a starved recorder lose one /clock message of a lockstep run).
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=400,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
# Transient local: a late subscriber (ros2 topic echo, the recorder) gets the latest status.
STATUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# The reference windows and the planned path: the latest one reaches a late subscriber.
REFERENCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
