"""What every edge shares, below the API and the browser view: the operator lease, the
mapping of wire messages to domain commands, and the one submit path to the service."""
