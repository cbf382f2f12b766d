"""What the loop runs: the runtime interface and outputs (:mod:`.base`), the sensor-driven
predictor (:mod:`.predict`), the reduced / adaptive DEM over the core's reduced scene
(:mod:`.scene`), and sensor height maps (:mod:`.heightmap`)."""
