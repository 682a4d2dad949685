"""MAVLink links behind one Transport interface: UDP datagrams, TCP and serial byte streams, opened by URL.

``base`` holds the protocol, ``udp`` / ``tcp`` / ``serial`` the implementations, ``registry`` the URL schemes
(``open_transport``, ``parse_url``) above them.
"""
