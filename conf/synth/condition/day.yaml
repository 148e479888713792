# Diffuse daylight (overcast or sun high behind clouds): the well-exposed, clean reference condition.
# Irradiance is in relative units: 1 = diffuse daylight falling on a white horizontal surface.
scene:
  scenes: [urban, rural, highway]  # scene types a recording may drive through (urban has traffic-light stops)
  texture: 1.0      # contrast of asphalt/verge texture (1 = typical worn asphalt, 0 = flat grey)
  lane_width: 3.5   # m
  pitch_std_deg: 0.25  # camera pitch from the suspension on road unevenness, std at 50 km/h (grows as sqrt(speed))
  pitch_hz: 1.5     # the body's pitch mode
light:
  ambient: 1.0      # diffuse irradiance on the ground and on objects
  sky: 1.2          # sky radiance at the horizon (falls to half toward the zenith)
  sun: 0.0          # extra direct-sun irradiance on sunlit surfaces (0: no direct sun)
  sun_azimuth_deg: 0.0    # sun direction relative to the road's initial heading, + = left
  sun_elevation_deg: 30.0 # sun height above the horizon (sets shadow length and the glare's image row)
  sun_radiance: 0.0 # radiance of the sun's disc where it is in view (0: hidden by clouds)
  glare: 0.0        # lens veiling glare around the sun: radiance glare / angle^2 at angle (deg) from it
  veil: 0.0         # stray light of the sun spread evenly over the image while the sun is in view
  specular: 0.0     # peak gain of the sun's reflection on the road below the sun (1 + specular x lobe)
  shadow: 0.0       # fraction of the direct sun blocked in object shadows
  headlights: 0.0   # own low beam: irradiance x 100 / z^2 in the beam at distance z (0: off)
  lamp_spacing: 0.0 # m between street lamps on urban stretches (0: none)
  lamp: 0.0         # ground irradiance right below a lamp (falls as cos^3 with distance)
  lamp_head: 0.0    # radiance of a lamp head as seen by the camera
  windows: 0.0      # radiance of lit building windows (about half the windows are lit)
  visibility: 600.0 # m, haze: contrast falls as exp(-z / visibility) toward the horizon sky
aps:
  fps: 20.0               # frame rate; exposure is capped by the frame period
  full_well: 10000.0      # electrons at saturation
  dynamic_range_db: 46.0  # full well / read noise: the real sensor's 0.54% of full scale
  sensitivity: 5.0e6      # electrons per second per unit irradiance (quantum efficiency x fill factor x optics)
  target: 0.35            # auto-exposure target mean, fraction of full scale
  exposure_min_us: 20.0
  exposure_max_frac: 0.9  # longest exposure, fraction of the frame period
  ae_rate: 0.5            # auto-exposure step: exposure *= (target / mean)^ae_rate per frame
  gain_fpn: 0.015         # per-pixel gain fixed-pattern noise (std, fraction)
  dark_current: 50.0      # electrons per second
  adc_bits: 10            # ADC resolution; codes are stored left-aligned in uint16
dvs:
  threshold: 0.3          # mean ON/OFF contrast threshold, log units (real DAVIS346: results/calibration.md)
  threshold_sigma: 0.03   # pixel-to-pixel threshold mismatch (std)
  refractory_us: 500.0    # dead time after an event
  cutoff_hz: 300.0        # photoreceptor bandwidth of bright pixels
  cutoff_irradiance: 0.05 # irradiance above which the bandwidth is full; below it scales with irradiance
  cutoff_min_frac: 0.01   # floor of the bandwidth in the dark, fraction of cutoff_hz
  knee: 1.0e-5 # irradiance below which the log response turns linear (dark current; ~0.1 lux)
  shot_noise_hz: 1.0e-4   # shot-noise events per pixel per second at black (a quarter at white)
  shot_white: 0.5         # irradiance counted as white for the shot-noise rate
  leak_hz: 0.0022         # leak events per pixel per second, all ON (the real sensor's static noise)
