"""GIS files of a plan: plan.geojson (QGIS and any RFC 7946 reader) and plan.kml (Google Earth); pure renderers."""

from gcs_planner.gis.plan_geojson import GEOJSON_FILE, plan_geojson, plan_geojson_text
from gcs_planner.gis.plan_kml import KML_FILE, KML_START, plan_kml

__all__ = ["GEOJSON_FILE", "KML_FILE", "KML_START", "plan_geojson", "plan_geojson_text", "plan_kml"]
