# Low sun near the horizon ahead of the car: glare, a bright reflection on the road, long hard shadows.
# The APS saturates in large regions while the DVS's log response still sees the texture and shadow edges.
# Parameters as in day.yaml; only the lighting differs.
defaults:
  - day
  - _self_
light:
  ambient: 0.5            # skylight only: the sun is low, the sky is clear
  sky: 1.6
  sun: 2.5                # direct sun on sunlit surfaces, 5x the skylight
  sun_azimuth_deg: 12.0   # nearly straight ahead, a little to the left
  sun_elevation_deg: 7.0  # low sun: long shadows, glare inside the field of view
  sun_radiance: 2.0e4     # the disc, 4 orders of magnitude above the sunlit road (a low sun through haze)
  glare: 300.0 # halo: radiance 300/angle^2 at angle (deg) from the sun: 12 at 5 deg, 3 at 10 deg
  veil: 0.15              # windscreen and lens stray light over the whole image while the sun is in view
  specular: 60.0          # low sun on asphalt: the road ahead glitters toward the sun
  shadow: 0.85            # hard shadows: 85% of the direct sun blocked
  visibility: 450.0
