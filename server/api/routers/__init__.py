"""One APIRouter per resource: health, models, status, metrics, scene."""
