"""Everything that runs: operator server, browser view, client, runtime loops, emulated testbed."""
