"""HTTP routes, one module per resource, each one ``APIRouter``."""
