# Builds the Heli3DoF plant binaries for FMI 2.0 and FMI 3.0 from one source tree.
# Normally driven by `heli3dof build-fmu`, which generates variables.h and the model
# descriptions from variables.toml and packages the FMUs.
cmake_minimum_required(VERSION 3.16)
project(Heli3DoF C)

set(FMI_HEADERS "" CACHE PATH "Folder with fmi2Functions.h and fmi3Functions.h (fmpy ships them)")
set(HELI_GENERATED "" CACHE PATH "Folder with the generated variables.h")
option(HELI_SANITIZE "Build with AddressSanitizer, LeakSanitizer and UBSan" OFF)

if(NOT EXISTS "${FMI_HEADERS}/fmi2Functions.h" OR NOT EXISTS "${FMI_HEADERS}/fmi3Functions.h")
  message(FATAL_ERROR "FMI_HEADERS must name a folder with the FMI 2 and FMI 3 headers")
endif()
if(NOT EXISTS "${HELI_GENERATED}/variables.h")
  message(FATAL_ERROR "HELI_GENERATED must name the folder with the generated variables.h")
endif()

set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

foreach(version 2 3)
  set(target heli_fmi${version})
  add_library(${target} SHARED model.c plant.c fmi${version}.c)
  target_include_directories(${target} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR} ${HELI_GENERATED})
  # the standard headers are not ours: no warnings from them
  target_include_directories(${target} SYSTEM PRIVATE ${FMI_HEADERS})
  target_compile_options(${target} PRIVATE -Wall -Wextra -Werror -Wpedantic -Wshadow
                         -Wstrict-prototypes -Wmissing-prototypes -fvisibility=hidden)
  target_link_libraries(${target} PRIVATE m)
  set_target_properties(${target} PROPERTIES
    OUTPUT_NAME Heli3DoF
    PREFIX ""
    LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fmi${version})
  if(HELI_SANITIZE)
    target_compile_options(${target} PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer)
    target_link_options(${target} PRIVATE -fsanitize=address,undefined)
  endif()
endforeach()
