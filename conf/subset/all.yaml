# Recordings whose manifest subset is "all": every recording.
name: all
