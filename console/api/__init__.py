"""The operator server: REST, websockets and the JSON-lines socket over one ControlService.

``create_app(service, settings)`` builds the FastAPI app; ``console.serve.serve`` runs it.
Handlers are thin: parse with the models of :mod:`console.protocol`, check token, lease and
rate, call the service, map its refusals to status codes.
"""

from console.api.app import create_app

__all__ = ["create_app"]
