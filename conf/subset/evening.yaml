# Recordings whose manifest subset is 'evening'.
name: evening
