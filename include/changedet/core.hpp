// changedet core: the types, checks, sequence readers and map container that every
// component builds on.
#pragma once

#include "changedet/core/check.hpp"
#include "changedet/core/file_storage.hpp"
#include "changedet/core/json.hpp"
#include "changedet/core/map_file.hpp"
#include "changedet/core/sequence.hpp"
#include "changedet/core/serialize.hpp"
#include "changedet/core/types.hpp"
