// Unit tests of the ego-motion component on synthetic data.
#include "changedet/egomotion.hpp"
#include "test_util.hpp"
