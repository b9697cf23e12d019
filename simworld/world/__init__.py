"""The simulated world, pure: unicycle dynamics with actuation gains and the localisation error model."""
