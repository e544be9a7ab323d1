# Cross toolchain for Linux aarch64 with Debian's g++-aarch64-linux-gnu (native/tools/cross_aarch64.sh).
# The tests run under qemu-user (CMAKE_CROSSCOMPILING_EMULATOR), also for GoogleTest's discovery.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(CMAKE_C_COMPILER aarch64-linux-gnu-gcc)
set(CMAKE_CXX_COMPILER aarch64-linux-gnu-g++)
set(MOTIONCLR_AARCH64_SYSROOT /usr/aarch64-linux-gnu CACHE PATH "Target libraries for qemu -L")
set(CMAKE_FIND_ROOT_PATH ${MOTIONCLR_AARCH64_SYSROOT})
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
# Eigen and nlohmann_json are header-only and architecture-independent: the host's serve.
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE BOTH)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE BOTH)
set(CMAKE_CROSSCOMPILING_EMULATOR qemu-aarch64 -L ${MOTIONCLR_AARCH64_SYSROOT})
