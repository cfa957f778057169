"""``ess faults``: the attack and fault campaign of issue 15 (hostile and broken bus traffic).

:mod:`tools.faults.inprocess` runs each case in the in-process loop with a third sender
(:class:`tools.faults.inprocess.ThirdSender` wraps the nodes' ``on_frame``);
:mod:`tools.faults.procs` runs the conflict cases across processes over ``udp_multicast`` in a
private network namespace; :mod:`tools.faults.cli` prints the table (and ``--json``).
"""
