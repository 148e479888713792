# Recordings whose manifest subset is 'day'.
name: day
