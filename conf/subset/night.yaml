# Recordings whose manifest subset is 'night'.
name: night
