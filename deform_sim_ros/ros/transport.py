"""UDPv4 only for the haptic loop's processes: no shared-memory port a stopped peer can hold.

Why. A Fast DDS publish into a peer's shared-memory port takes that port's interprocess mutex.
A process stopped (SIGSTOP, a debugger, a stalled VM) or killed while it holds the mutex — inside
its own publish into that port, or taking a message out of its own port — keeps it, and every
other process that sends into the port waits until it resumes (killed: one send per second, Fast
DDS's port health check, for a minute). rclpy holds the GIL through ``publish()``, so the whole
sending process stops with it. Seen here (py-spy: ``Publisher.publish`` →
``SharedMemTransport::send`` → ``SharedMemManager::Port::try_push`` → ``interprocess_mutex::lock``):

- probe_node held by a stopped sim_node, its stale watchdog with it (4 of 400 SIGSTOPs of
  sim_node held it 0.40–0.63 s);
- sim_node's physics thread held by its own stopped mesh process (no wrench left sim_node until
  SIGCONT);
- a device process held by a sim_node stopped while it was sending a wrench into *probe_node's*
  port: the device's publish of its pose into that port waited, and the zero force probe_node sent
  in that freeze reached it 0.34–0.80 s late (3 of 20 SIGSTOPs).

A UDP send on loopback never waits for its receiver, and a process with UDP locators only has no
shared-memory port anyone can send into. So sim_node, probe_node and probe_node's deadman use UDPv4
only; a peer on the default transports then reaches them over UDP. (A large Marker keeps shared
memory: sim_node's mesh process gets the caller's transports back.)

How, for rmw_fastrtps_cpp (Jazzy):

- ``ROS_AUTOMATIC_DISCOVERY_RANGE`` SUBNET or SYSTEM_DEFAULT: ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``.
- ``LOCALHOST`` (or the older ``ROS_LOCALHOST_ONLY=1``): rmw_fastrtps (``participant.cpp``) replaces
  the built-in transports by its own pair, shared memory and UDPv4, whatever
  ``FASTDDS_BUILTIN_TRANSPORTS`` says. Instead a Fast DDS profile (:data:`LOOPBACK_UDP_PROFILE`) with
  one UDPv4 transport bound to 127.0.0.1, discovery by unicast to 127.0.0.1 (32 participant ports,
  as the LOCALHOST range) and no multicast locator — the same reach as LOCALHOST — is the default
  participant profile (``FASTRTPS_DEFAULT_PROFILES_FILE``), and the range is left to it
  (``SYSTEM_DEFAULT``).

A user's own Fast DDS profile file, a ``FASTDDS_BUILTIN_TRANSPORTS`` of their choosing
(:func:`avoid_shared_memory_stalls`), or another RMW is left as it is.
"""
from __future__ import annotations

import hashlib
import os
import tempfile

# one UDPv4 transport on the loopback interface, discovery by unicast to 127.0.0.1 (32 participant
# ports, as rmw_fastrtps's LOCALHOST range), no multicast locator, no shared memory
LOOPBACK_UDP_PROFILE = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>deform_sim_ros_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList><address>127.0.0.1</address></interfaceWhiteList>
      <maxInitialPeersRange>32</maxInitialPeersRange>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="deform_sim_ros_udp_only" is_default_profile="true">
    <rtps>
      <userTransports><transport_id>deform_sim_ros_udp_loopback</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
      <builtin>
        <metatrafficUnicastLocatorList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
        </initialPeersList>
      </builtin>
      <defaultUnicastLocatorList>
        <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
      </defaultUnicastLocatorList>
    </rtps>
  </participant>
</profiles>
"""

_TRANSPORT_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY",
                   "FASTDDS_BUILTIN_TRANSPORTS")


def loopback_profile(directory: str | None = None) -> str:
    """The path of a file holding :data:`LOOPBACK_UDP_PROFILE`: one per user and content in the
    temporary directory (its name carries the uid and the text's SHA-1), written once (whole, then
    renamed) and shared by every process that uses it, so that none is left behind per start (a
    child killed before its participant read a per-start file used to leave that file). A file of
    that name that is not this user's or holds other text is replaced; where it cannot be, a file
    of this start is used."""
    directory = directory or tempfile.gettempdir()
    key = hashlib.sha1(LOOPBACK_UDP_PROFILE.encode()).hexdigest()[:12]
    path = os.path.join(directory, f"deform_sim_ros_udp_{os.getuid()}_{key}.xml")
    try:
        if os.stat(path).st_uid == os.getuid():
            with open(path) as f:
                if f.read() == LOOPBACK_UDP_PROFILE:
                    return path
    except OSError:
        pass
    fd, tmp = tempfile.mkstemp(prefix="deform_sim_ros_udp_", suffix=".xml", dir=directory)
    with os.fdopen(fd, "w") as f:
        f.write(LOOPBACK_UDP_PROFILE)
    try:
        os.replace(tmp, path)
    except OSError:
        return tmp
    return path


def _fastrtps(env) -> bool:
    return env.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") in ("", "rmw_fastrtps_cpp")


def _localhost(env) -> bool:
    rng = env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "")
    return rng.upper() == "LOCALHOST" or (not rng and env.get("ROS_LOCALHOST_ONLY") == "1")


def udp_only_environment(environ) -> dict:
    """``environ`` (a mapping, not changed) with its DDS transports set to UDPv4 only (module
    docstring): the profile under LOCALHOST, ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` under the other
    ranges. A user's profile file or another RMW: unchanged."""
    env = dict(environ)
    if not _fastrtps(env) or env.get("FASTRTPS_DEFAULT_PROFILES_FILE") or env.get("FASTDDS_DEFAULT_PROFILES_FILE"):
        return env
    if _localhost(env):
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = loopback_profile()
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
        env.pop("ROS_LOCALHOST_ONLY", None)
        env.pop("FASTDDS_BUILTIN_TRANSPORTS", None)
    else:
        env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    return env


def avoid_shared_memory_stalls(environ=None) -> dict:
    """Set this process's environment (or ``environ``) to UDPv4 only, before ``rclpy.init``, unless
    the user chose the transports (``FASTDDS_BUILTIN_TRANSPORTS`` set, a profile file, another RMW).

    Returns what it changed, each variable's former value (None: it was unset): the environment a
    child should set to get the caller's transports back (sim_node's mesh process)."""
    env = os.environ if environ is None else environ
    if env.get("FASTDDS_BUILTIN_TRANSPORTS"):
        return {}
    new = udp_only_environment(env)
    before = {k: env.get(k) for k in _TRANSPORT_VARS if env.get(k) != new.get(k)}
    for k in before:
        if k in new:
            env[k] = new[k]
        else:
            env.pop(k, None)
    return before
