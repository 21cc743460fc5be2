# Builds the Heli3DoF plant binaries for FMI 2.0 and FMI 3.0 from one source tree.
# Normally driven by `heli3dof build-fmu`, which generates variables.h and the model
# descriptions from variables.toml and packages the FMUs. Cross builds (Windows x86-64 with
# mingw-w64, Linux ARM64) set CMAKE_SYSTEM_NAME and CMAKE_C_COMPILER on the command line
# (orchestrator/fmu/platforms.py says how).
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
  if(WIN32)
    # The standard headers mark the FMI functions __declspec(dllexport), so the DLL exports those
    # and nothing else; -static links the compiler's runtime in (the DLL needs only system DLLs),
    # -s leaves the symbol table out (the export table is all an importer reads).
    target_link_options(${target} PRIVATE -static -s -Wl,--no-insert-timestamp)
    # C99 printf family (%zu) from mingw-w64 itself instead of msvcrt.dll's
    target_compile_definitions(${target} PRIVATE __USE_MINGW_ANSI_STDIO=1)
  else()
    target_link_libraries(${target} PRIVATE m)
  endif()
  # a DLL is a RUNTIME artifact for CMake, a .so a LIBRARY one
  set_target_properties(${target} PROPERTIES
    OUTPUT_NAME Heli3DoF
    PREFIX ""
    LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fmi${version}
    RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fmi${version}
    ARCHIVE_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/fmi${version}/import)
  if(HELI_SANITIZE)
    target_compile_options(${target} PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer)
    target_link_options(${target} PRIVATE -fsanitize=address,undefined)
  endif()
endforeach()
