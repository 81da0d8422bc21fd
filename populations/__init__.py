"""The shipped human populations (``cotransport.studies.population``)."""
