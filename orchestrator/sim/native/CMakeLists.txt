# The native helpers of the orchestrator (not part of any FMU): the lockstep stepper and the
# closed-loop kernel, one shared library.
cmake_minimum_required(VERSION 3.16)
project(heli_lockstep C)
set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
add_library(heli_lockstep SHARED lockstep.c kernel.c)
# no a * b + c contraction: the kernel must round as numpy does
target_compile_options(heli_lockstep PRIVATE -Wall -Wextra -Werror -Wpedantic -Wmissing-prototypes
                       -ffp-contract=off)
target_link_libraries(heli_lockstep PRIVATE m)
