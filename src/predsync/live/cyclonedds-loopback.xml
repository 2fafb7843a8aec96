<?xml version="1.0" encoding="UTF-8"?>
<!-- predsync live: Cyclone DDS on one host. Every packet stays on 127.0.0.1 (multicast off,
     the only peer is this host); discovery probes participant indices 0..MaxAutoParticipantIndex
     on it, so the maximum must cover the processes of one run (the launcher fills it in).
     Several hosts: see docs/live.md ("Several hosts"). -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>{max_participant_index}</MaxAutoParticipantIndex>
      <Peers><Peer address="127.0.0.1"/></Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
