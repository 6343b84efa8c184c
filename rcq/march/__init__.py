"""The ray machinery: intervals, segments, skipping, the march, single scattering, twins."""
