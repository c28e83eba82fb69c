"""The toolkit every SAM node's entry point shares (see README.md): cli, params, diagnostics,
realtime, wire, sent, testing."""

#: The namespace every SAM node runs in unless remapped (``-r __ns:=/other``): its relative topic
#: and service names resolve under ``/sam``.
NAMESPACE = 'sam'
