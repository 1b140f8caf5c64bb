# sar_gym._core: the compiled physics kernel and env step (sar_gym/_native), built by
# scikit-build-core with nanobind (pyproject.toml). `pip install -e .` or `pip wheel .` runs it.
cmake_minimum_required(VERSION 3.18)
project(sar_gym_core LANGUAGES NONE)

# Say what is missing instead of CMake's generic error when there is no C++ compiler.
include(CheckLanguage)
check_language(CXX)
if(NOT CMAKE_CXX_COMPILER)
  message(FATAL_ERROR
    "sar_gym needs a C++17 compiler to build its physics kernel (sar_gym._core), and CMake found "
    "none. Install one (Debian/Ubuntu: `apt-get install g++`; Fedora: `dnf install gcc-c++`; "
    "macOS: `xcode-select --install`; Windows: Visual Studio Build Tools) or set CXX, then rerun "
    "`pip install -e .`.")
endif()
enable_language(CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)
execute_process(COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
                OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)

nanobind_add_module(_core NB_STATIC sar_gym/_native/bindings.cpp)
# -O3 and FMA contraction where the target has FMA; no -march=native: the wheel runs on any
# x86-64 (see kernel.py on the arithmetic this changes against numba's).
if(NOT MSVC)
  target_compile_options(_core PRIVATE -O3 -ffp-contract=fast -fno-math-errno)
endif()
install(TARGETS _core LIBRARY DESTINATION sar_gym)
