"""Live runs: every node its own OS process, messages over Cyclone DDS (docs/live.md).

The data flow of ``predsync live`` and the module that owns each step::

    scenario, design  -> spec       node specs: each process's local data only
                      -> launcher   one process per node, READY / START t0 / DONE, faults
    each process      -> agent      node + plant + receiver + transport + log, one loop
                         clock      absolute deadlines t0 + k * period
                         inbox      arrived stamped messages -> the node's inbox (policies)
                         transport  DDS participant, a writer / reader per edge, readiness
                         messages   the ROS 2-compatible sample type, topics, QoS
                         plant      the plant callback (simulated, a user's, played back)
                         log        per-step arrays and the received-message journal
    logs              -> merge      SimulationResult + message_delay, latencies, misses
                      -> replay     the same step code in one loop from message_delay
                      -> report     DIR/index.html; bench: agents that hold a period
    session           run_live(), the whole run (what the CLI calls)

Only ``agent``, ``clock``, ``inbox``, ``transport``, ``messages``, ``plant``, ``log`` and
``spec`` run inside a node process; they import numpy and Cyclone DDS, not the scientific
stack.
"""
