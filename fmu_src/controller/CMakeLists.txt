# Builds the controller FMU's binaries (heli3dof export-controller) for FMI 2.0 and FMI 3.0 from
# ctl.c, the FMI layers and one export's generated ctl_data.h. Driven by
# orchestrator/fmu/controller.py; cross builds as for the plant (orchestrator/fmu/platforms.py).
cmake_minimum_required(VERSION 3.16)
project(Heli3DoFController C)

set(FMI_HEADERS "" CACHE PATH "Folder with fmi2Functions.h and fmi3Functions.h (fmpy ships them)")
set(CTL_GENERATED "" CACHE PATH "Folder with the generated ctl_data.h")
option(HELI_SANITIZE "Build with AddressSanitizer, LeakSanitizer and UBSan" OFF)
set(CTL_VERSIONS "2;3" CACHE STRING "FMI versions to build")

if(NOT EXISTS "${FMI_HEADERS}/fmi2Functions.h" OR NOT EXISTS "${FMI_HEADERS}/fmi3Functions.h")
  message(FATAL_ERROR "FMI_HEADERS must name a folder with the FMI 2 and FMI 3 headers")
endif()
if(NOT EXISTS "${CTL_GENERATED}/ctl_data.h")
  message(FATAL_ERROR "CTL_GENERATED must name the folder with the generated ctl_data.h")
endif()

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

foreach(version ${CTL_VERSIONS})
  set(target ctl_fmi${version})
  add_library(${target} SHARED ctl.c ctl_fmi${version}.c)
  # the parent folder: fmi3_unused.h, shared with the plant's FMI 3 layer
  target_include_directories(${target} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_CURRENT_SOURCE_DIR}/..
                             ${CTL_GENERATED})
  target_include_directories(${target} SYSTEM PRIVATE ${FMI_HEADERS})
  # no a * b + c contraction: the map is summed as numpy (and the orchestrator's kernel) sums it
  target_compile_options(${target} PRIVATE -Wall -Wextra -Werror -Wpedantic -Wshadow -Wstrict-prototypes
                         -Wmissing-prototypes -fvisibility=hidden -ffp-contract=off)
  if(WIN32)
    target_link_options(${target} PRIVATE -static -s -Wl,--no-insert-timestamp)
    target_compile_definitions(${target} PRIVATE __USE_MINGW_ANSI_STDIO=1)
  else()
    target_link_libraries(${target} PRIVATE m)
  endif()
  set_target_properties(${target} PROPERTIES
    OUTPUT_NAME Heli3DoFController
    PREFIX ""
    LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fmi${version}
    RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fmi${version}
    ARCHIVE_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fmi${version}/import)
  if(HELI_SANITIZE)
    target_compile_options(${target} PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer)
    target_link_options(${target} PRIVATE -fsanitize=address,undefined)
  endif()
endforeach()
