# Recordings whose manifest subset is 'day_sun'.
name: day_sun
