"""The flight controller: the seed's sliding-mode cascade on unit quaternions."""
