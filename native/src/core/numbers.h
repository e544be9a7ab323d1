// Locale-free number parsing for text the engine reads: model metadata, CLI options. Declared
// in the public motionclr/platform.h, which the CLI uses too.
#pragma once
#include "motionclr/platform.h"
