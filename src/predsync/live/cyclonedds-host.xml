<?xml version="1.0" encoding="UTF-8"?>
<!-- predsync live: Cyclone DDS on one host of a run (the launcher fills in the braces).
     Packets go out on this host's address only; multicast is off and every host of the run
     is a unicast peer (on one host: 127.0.0.1, itself). Discovery probes the participant
     indices 0..MaxAutoParticipantIndex of every peer, so the maximum is the same on every
     host and covers the most populated one (its processes + 2, at most 119: index 120 would
     take the next domain's ports). A participant silent for LeaseDuration is dropped
     (a stalled node); SPDPInterval and InitialLocatorPruneDelay keep re-probing peers whose
     first discovery datagram was lost. A node that leaves does not wait for the acks of its
     last messages (WriterLingerDuration: Cyclone waits up to 1 s; they are never used).
     See docs/live.md ("Hosts"). -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces><NetworkInterface address="{address}"/></Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>{max_participant_index}</MaxAutoParticipantIndex>
      <Peers>{peers}</Peers>
      <LeaseDuration>{lease}</LeaseDuration>
      <SPDPInterval>2s</SPDPInterval>
      <InitialLocatorPruneDelay>300s</InitialLocatorPruneDelay>
    </Discovery>
    <Internal>
      <WriterLingerDuration>0.05s</WriterLingerDuration>
    </Internal>
  </Domain>
</CycloneDDS>
