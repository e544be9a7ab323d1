cmake_minimum_required(VERSION 3.18)
project(motionclr VERSION 0.1.0 LANGUAGES CXX)

# One build for the shared library, the Python module, the CLI and the tests.
# Outputs: build/bin (CLI, tests), build/lib (library), build/python/motionclr (package).
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)

# Off by default: the library is compiled for a baseline CPU and picks its kernels at load
# (ops/kernels.h, docs/cpu-dispatch.md). On, every file is also tuned for the build machine
# (-march=native), which makes the binary unfit for other CPUs: local experiments only;
# native/tools/package_addon.py refuses such a build.
option(MOTIONCLR_NATIVE_ARCH "Also tune every file for the build machine's CPU (-march=native; not portable)" OFF)
option(MOTIONCLR_BUILD_TESTS "Build the GoogleTest suite" ON)
option(MOTIONCLR_BUILD_PYTHON "Build the pybind11 module" ON)
option(MOTIONCLR_FUZZ "Build libFuzzer targets (needs clang; implies MOTIONCLR_SANITIZE)" OFF)
option(MOTIONCLR_SANITIZE "Instrument everything with AddressSanitizer and UBSan (tests/run_all.sh's sanitizer lane)" OFF)
# The tests read the PyTorch reference fixtures from here; a second build tree (build/asan) points
# it at the main build's fixtures instead of generating them again.
set(MOTIONCLR_FIXTURE_DIR "${CMAKE_BINARY_DIR}/fixtures" CACHE PATH "Reference fixtures for the native tests")
if(MOTIONCLR_FUZZ)
  set(MOTIONCLR_SANITIZE ON)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3 REQUIRED)
find_package(Threads REQUIRED)

# Compiler-specific flags are guarded so MSVC and Apple clang builds stay clean.
#
# Target: a baseline for the whole library (x86-64-v2 on x86-64: SSE4.2 and POPCNT, no AVX; the
# compiler's default elsewhere, e.g. ARMv8-A with NEON), and the kernel families of ops/kernels.h
# each compiled with their own flags below, chosen at load from cpuid.
set(MOTIONCLR_OPT_FLAGS "")
# The processor the code is compiled for, which is not always CMAKE_SYSTEM_PROCESSOR (the host's
# on macOS and for MSVC): Apple clang builds for CMAKE_OSX_ARCHITECTURES, MSVC for the toolset's
# architecture (-A x64 / -A ARM64 or the Native Tools prompt).
set(MOTIONCLR_TARGET_ARCH "${CMAKE_SYSTEM_PROCESSOR}")
if(APPLE AND CMAKE_OSX_ARCHITECTURES)
  list(LENGTH CMAKE_OSX_ARCHITECTURES _n_archs)
  if(_n_archs GREATER 1)
    # The baseline and kernel flags are x86-only options that the arm64 slice would reject.
    message(FATAL_ERROR "CMAKE_OSX_ARCHITECTURES=${CMAKE_OSX_ARCHITECTURES}: build one architecture per "
      "build tree (arm64 or x86_64) and join the two modules with lipo if a universal one is wanted")
  endif()
  set(MOTIONCLR_TARGET_ARCH "${CMAKE_OSX_ARCHITECTURES}")
elseif(MSVC AND CMAKE_CXX_COMPILER_ARCHITECTURE_ID)
  set(MOTIONCLR_TARGET_ARCH "${CMAKE_CXX_COMPILER_ARCHITECTURE_ID}")
endif()
set(MOTIONCLR_X86_64 OFF)
set(MOTIONCLR_ARM64 OFF)
if(MOTIONCLR_TARGET_ARCH MATCHES "^(x86_64|AMD64|amd64|x64)$")
  set(MOTIONCLR_X86_64 ON)
elseif(MOTIONCLR_TARGET_ARCH MATCHES "^(aarch64|arm64|ARM64)$")
  set(MOTIONCLR_ARM64 ON)
endif()
# GCC-style command lines (GCC, clang, Apple clang); clang-cl takes MSVC's, like cl.exe.
set(MOTIONCLR_GNU_FLAGS OFF)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang" AND NOT CMAKE_CXX_COMPILER_FRONTEND_VARIANT STREQUAL "MSVC")
  set(MOTIONCLR_GNU_FLAGS ON)
endif()
if(MOTIONCLR_GNU_FLAGS)
  include(CheckCXXCompilerFlag)
  if(MOTIONCLR_NATIVE_ARCH)
    check_cxx_compiler_flag(-march=native MOTIONCLR_HAS_MARCH_NATIVE)
    if(MOTIONCLR_HAS_MARCH_NATIVE)
      list(APPEND MOTIONCLR_OPT_FLAGS -march=native)
    endif()
  elseif(MOTIONCLR_X86_64)
    check_cxx_compiler_flag(-march=x86-64-v2 MOTIONCLR_HAS_MARCH_V2)
    if(MOTIONCLR_HAS_MARCH_V2)
      list(APPEND MOTIONCLR_OPT_FLAGS -march=x86-64-v2)
    else()
      list(APPEND MOTIONCLR_OPT_FLAGS -msse4.2 -mpopcnt)  # older compilers: the same set by name
    endif()
  endif()
  list(APPEND MOTIONCLR_OPT_FLAGS -Wall -Wextra)
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    # GCC 12 reports false positives inside its own AVX-512 intrinsics headers (GCC PR 105593).
    list(APPEND MOTIONCLR_OPT_FLAGS -Wno-maybe-uninitialized)
  endif()
elseif(MSVC)
  # No /arch: the x64 default (SSE2) is the baseline; the kernel files get /arch:AVX2 or AVX512.
  # /utf-8: the sources are UTF-8 (comments, the tests' string literals), not the code page.
  list(APPEND MOTIONCLR_OPT_FLAGS /W3 /bigobj /utf-8)
endif()
# The kernel families beyond the baseline (x86-64 only): per-file flags and a define that
# compiles the family in (ops/kernels_<family>.cpp compile to a null table without it).
set(MOTIONCLR_KERNEL_FAMILIES "")
if(MOTIONCLR_X86_64)
  if(MOTIONCLR_GNU_FLAGS)
    set(_k_avx2 -mavx2 -mfma -mf16c)
    set(_k_avx512 ${_k_avx2} -mavx512f -mavx512bw -mavx512dq -mavx512vl)
    set(MOTIONCLR_KERNEL_FLAGS_avx2 ${_k_avx2})
    set(MOTIONCLR_KERNEL_FLAGS_avx512 ${_k_avx512})
    list(APPEND MOTIONCLR_KERNEL_FAMILIES avx2 avx512)
    check_cxx_compiler_flag(-mavx512bf16 MOTIONCLR_HAS_AVX512BF16_FLAG)
    if(MOTIONCLR_HAS_AVX512BF16_FLAG)
      set(MOTIONCLR_KERNEL_FLAGS_avx512bf16 ${_k_avx512} -mavx512bf16)
      list(APPEND MOTIONCLR_KERNEL_FAMILIES avx512bf16)
    endif()
  elseif(MSVC)
    # The bf16 dot kernel needs a GCC/Clang vector cast; MSVC builds run bf16 on avx512's
    # portable rounding (ops/kernels_impl.h).
    set(MOTIONCLR_KERNEL_FLAGS_avx2 /arch:AVX2)
    set(MOTIONCLR_KERNEL_FLAGS_avx512 /arch:AVX512)
    list(APPEND MOTIONCLR_KERNEL_FAMILIES avx2 avx512)
  endif()
endif()
# ARM64: the neon family (ops/kernels_neon.cpp) needs no flags, since NEON is part of the default
# ARMv8-A target of GCC, Clang, Apple clang and MSVC; the file itself compiles its family only for
# an AArch64 target (__aarch64__ / _M_ARM64), so a universal macOS build gets it in the arm64 slice.
set(MOTIONCLR_KERNEL_FAMILIES_SHOWN ${MOTIONCLR_KERNEL_FAMILIES})
if(MOTIONCLR_ARM64)
  list(APPEND MOTIONCLR_KERNEL_FAMILIES_SHOWN neon)
endif()
foreach(family ${MOTIONCLR_KERNEL_FAMILIES})
  string(TOUPPER ${family} _up)
  set_source_files_properties(${CMAKE_SOURCE_DIR}/native/src/ops/kernels_${family}.cpp PROPERTIES
    COMPILE_OPTIONS "${MOTIONCLR_KERNEL_FLAGS_${family}}"
    COMPILE_DEFINITIONS "MOTIONCLR_HAVE_${_up}_KERNELS=1")
endforeach()
if(MOTIONCLR_NATIVE_ARCH)
  # Marks the binary (kernels::build_target()) so that the packaging script can refuse it.
  set_source_files_properties(${CMAKE_SOURCE_DIR}/native/src/ops/dispatch.cpp PROPERTIES
    COMPILE_DEFINITIONS "MOTIONCLR_NATIVE_BUILD=1")
endif()
message(STATUS "motionclr kernel families: generic ${MOTIONCLR_KERNEL_FAMILIES_SHOWN} (baseline: ${MOTIONCLR_OPT_FLAGS})")

# Sanitizers apply to every target alike: instrumented and plain objects must not be mixed (ASan
# container annotations differ), and UBSan stops at the first report so a test cannot pass over it.
if(MOTIONCLR_SANITIZE)
  if(NOT MOTIONCLR_GNU_FLAGS)
    message(FATAL_ERROR "MOTIONCLR_SANITIZE needs GCC or clang")
  endif()
  set(MOTIONCLR_SAN_FLAGS -fsanitize=address,undefined -fno-sanitize-recover=undefined
      -fno-omit-frame-pointer -g)
  if(MOTIONCLR_FUZZ)
    # Coverage feedback for libFuzzer in the library itself; the harnesses add the driver.
    list(APPEND MOTIONCLR_SAN_FLAGS -fsanitize=fuzzer-no-link)
  endif()
  add_compile_options(${MOTIONCLR_SAN_FLAGS})
  add_link_options(${MOTIONCLR_SAN_FLAGS})
endif()

# The library: every .cpp under native/src (each subfolder is one concern), compiled once
# into an object library and linked both as a static archive (CLI, tests, Python module)
# and as a shared library for embedders.
file(GLOB_RECURSE MOTIONCLR_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/native/src/*.cpp)
# Usage requirements shared by everything that compiles or links the engine.
add_library(motionclr_usage INTERFACE)
target_include_directories(motionclr_usage INTERFACE ${CMAKE_SOURCE_DIR}/native/include)
target_link_libraries(motionclr_usage INTERFACE Eigen3::Eigen nlohmann_json::nlohmann_json Threads::Threads)
# Eigen's own OpenMP threading is not used; we parallelise explicitly (core/threading).
target_compile_definitions(motionclr_usage INTERFACE EIGEN_DONT_PARALLELIZE)
# Architecture flags must be identical for every translation unit that shares Eigen types:
# Eigen's allocation alignment depends on them, and a mismatch corrupts the heap. (The kernel
# files' own flags are safe: they include no Eigen, ops/kernels.h.)
target_compile_options(motionclr_usage INTERFACE ${MOTIONCLR_OPT_FLAGS})

add_library(motionclr_obj OBJECT ${MOTIONCLR_SOURCES})
target_include_directories(motionclr_obj PRIVATE ${CMAKE_SOURCE_DIR}/native/src)
target_link_libraries(motionclr_obj PUBLIC motionclr_usage)
target_compile_options(motionclr_obj PRIVATE ${MOTIONCLR_OPT_FLAGS})

add_library(motionclr_core STATIC $<TARGET_OBJECTS:motionclr_obj>)
target_link_libraries(motionclr_core PUBLIC motionclr_usage)
add_library(motionclr SHARED $<TARGET_OBJECTS:motionclr_obj>)
target_link_libraries(motionclr PUBLIC motionclr_usage)
# The sources carry no __declspec(dllexport): on Windows the DLL exports every symbol instead
# (and so gets an import library embedders can link).
set_target_properties(motionclr PROPERTIES WINDOWS_EXPORT_ALL_SYMBOLS ON)

if(EXISTS ${CMAKE_SOURCE_DIR}/native/cli/main.cpp)
  file(GLOB MOTIONCLR_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/native/cli/*.cpp)
  add_executable(motionclr_cli ${MOTIONCLR_CLI_SOURCES})
  set_target_properties(motionclr_cli PROPERTIES OUTPUT_NAME motionclr)
  target_link_libraries(motionclr_cli PRIVATE motionclr_core)
  # The public headers (motionclr_usage) and its own folder only: a front end of the library
  # reaches nothing under native/src.
  target_include_directories(motionclr_cli PRIVATE ${CMAKE_SOURCE_DIR}/native)
  target_compile_options(motionclr_cli PRIVATE ${MOTIONCLR_OPT_FLAGS})
  if(WIN32)
    target_link_libraries(motionclr_cli PRIVATE psapi)  # GetProcessMemoryInfo (cli/bench.cpp)
  endif()
endif()

if(MOTIONCLR_BUILD_PYTHON AND EXISTS ${CMAKE_SOURCE_DIR}/native/python/module.cpp)
  if(CMAKE_CROSSCOMPILING)
    # The host's interpreter knows nothing of the target's Python: its headers come from
    # Python3_INCLUDE_DIR and the module's file name from PYTHON_MODULE_EXTENSION (what
    # native/tools/package_addon.py --build-for passes), and pybind11 runs no interpreter (that
    # needs a pybind11 with cross-compiling support: pip's 3.x, not Debian 12's 2.10).
    set(PYBIND11_USE_CROSSCOMPILING ON)
    find_package(Python3 COMPONENTS Development.Module REQUIRED)
  else()
    find_package(Python3 COMPONENTS Interpreter Development.Module REQUIRED)
  endif()
  find_package(pybind11 CONFIG REQUIRED)
  file(GLOB MOTIONCLR_PY_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/native/python/*.cpp)
  pybind11_add_module(_motionclr ${MOTIONCLR_PY_SOURCES})
  # Public headers only (through motionclr_usage), like the CLI.
  target_link_libraries(_motionclr PRIVATE motionclr_core)
  target_compile_options(_motionclr PRIVATE ${MOTIONCLR_OPT_FLAGS})
  # A generator expression keeps multi-config generators (Visual Studio, Xcode) from adding a
  # Release/ folder: the module must sit beside the package's Python files.
  set_target_properties(_motionclr PROPERTIES LIBRARY_OUTPUT_DIRECTORY $<1:${CMAKE_BINARY_DIR}/python/motionclr>)
  # The pure-Python part of the package is copied next to the extension.
  file(GLOB MOTIONCLR_PY_FILES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/native/python/motionclr/*.py)
  foreach(f ${MOTIONCLR_PY_FILES})
    get_filename_component(n ${f} NAME)
    configure_file(${f} ${CMAKE_BINARY_DIR}/python/motionclr/${n} COPYONLY)
  endforeach()
  # Bindings only the tests use (parity checks of internals), in their own module beside the
  # package, so the product module carries none of them and packaging never picks them up.
  if(MOTIONCLR_BUILD_TESTS)
    file(GLOB MOTIONCLR_PY_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/native/python/testing/*.cpp)
    pybind11_add_module(_motionclr_testing ${MOTIONCLR_PY_TEST_SOURCES})
    target_link_libraries(_motionclr_testing PRIVATE motionclr_core)
    target_include_directories(_motionclr_testing PRIVATE ${CMAKE_SOURCE_DIR}/native/src)
    target_compile_options(_motionclr_testing PRIVATE ${MOTIONCLR_OPT_FLAGS})
    set_target_properties(_motionclr_testing PROPERTIES LIBRARY_OUTPUT_DIRECTORY $<1:${CMAKE_BINARY_DIR}/python>)
  endif()
endif()

# GoogleTest from source (e.g. /usr/src/googletest) for cross builds, where the host's compiled
# libgtest is for the wrong architecture (native/tools/cross_aarch64.sh).
set(MOTIONCLR_GTEST_SOURCE "" CACHE PATH "Build GoogleTest from this source tree instead of find_package")
if(MOTIONCLR_BUILD_TESTS)
  if(MOTIONCLR_GTEST_SOURCE)
    set(INSTALL_GTEST OFF CACHE BOOL "" FORCE)
    set(BUILD_GMOCK OFF CACHE BOOL "" FORCE)
    add_subdirectory(${MOTIONCLR_GTEST_SOURCE} ${CMAKE_BINARY_DIR}/googletest EXCLUDE_FROM_ALL)
    if(NOT TARGET GTest::gtest)  # GoogleTest >= 1.11 defines the aliases itself
      add_library(GTest::gtest ALIAS gtest)
      add_library(GTest::gtest_main ALIAS gtest_main)
    endif()
  else()
    find_package(GTest REQUIRED)
  endif()
  enable_testing()
  file(GLOB MOTIONCLR_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/tests/native/*.cpp)
  if(MOTIONCLR_TEST_SOURCES)
    add_executable(motionclr_tests ${MOTIONCLR_TEST_SOURCES})
    target_link_libraries(motionclr_tests PRIVATE motionclr_core GTest::gtest GTest::gtest_main)
    target_include_directories(motionclr_tests PRIVATE ${CMAKE_SOURCE_DIR}/native/src)
    # Tests find the repo (and ../shared beside it) and the fixtures that
    # tests/fixtures/generate_all.py writes with the PyTorch reference.
    target_compile_definitions(motionclr_tests PRIVATE
      MOTIONCLR_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
      MOTIONCLR_FIXTURE_DIR="${MOTIONCLR_FIXTURE_DIR}")
    include(GoogleTest)
    gtest_discover_tests(motionclr_tests DISCOVERY_TIMEOUT 60)
  endif()
endif()

if(MOTIONCLR_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "MOTIONCLR_FUZZ needs clang (libFuzzer); configure with CXX=clang++")
  endif()
  # The library is compiled once, instrumented (MOTIONCLR_SAN_FLAGS above: ASan, fatal UBSan,
  # fuzzer coverage), and every harness links it with libFuzzer's driver. The same objects also
  # serve the sanitized GoogleTest binary of that build tree.
  file(GLOB MOTIONCLR_FUZZ_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/native/fuzz/*.cpp)
  foreach(src ${MOTIONCLR_FUZZ_SOURCES})
    get_filename_component(name ${src} NAME_WE)
    add_executable(${name} ${src})
    target_include_directories(${name} PRIVATE ${CMAKE_SOURCE_DIR}/native/src)
    target_link_libraries(${name} PRIVATE motionclr_core)
    target_compile_options(${name} PRIVATE ${MOTIONCLR_OPT_FLAGS})
    target_link_options(${name} PRIVATE -fsanitize=fuzzer)
  endforeach()
endif()
