# firmware/target: the STM32F407 images (hardware_stack, core15) and, with LH_QEMU_TESTS, the
# Cortex-M4 test images of firmware/tests/target run under qemu-system-arm.
# Included from firmware/CMakeLists.txt when LH_TARGET is set (the toolchain file
# firmware/cmake/arm-none-eabi.cmake sets it); also works as a top-level project:
#   cmake -S firmware/target -B build -DCMAKE_TOOLCHAIN_FILE=firmware/cmake/arm-none-eabi.cmake
cmake_minimum_required(VERSION 3.25)
if(CMAKE_SOURCE_DIR STREQUAL CMAKE_CURRENT_SOURCE_DIR)
  project(lh_firmware_target C ASM)
  enable_testing()
endif()

set(LH_FW_DIR ${CMAKE_CURRENT_SOURCE_DIR}/..)
set(LH_TARGET_BOARDS "hardware_stack;core15" CACHE STRING
    "board images to build: hardware_stack, core15 (empty for none)")
option(LH_ONBOARD_DECODE "run the decoder on the board and send ANGLES frames" OFF)
option(LH_SEND_PULSES "send PULSES frames (off: angles only, needs LH_ONBOARD_DECODE)" ON)
option(LH_QEMU_TESTS "build the Cortex-M4 test images and register them with ctest" OFF)
option(LH_SIZE_ENFORCE "fail the build when core15 exceeds its flash/RAM budget" ON)
set(LH_CORE15_FLASH_BUDGET 32768 CACHE STRING "core15 flash budget, bytes")
set(LH_CORE15_RAM_BUDGET 16384 CACHE STRING "core15 RAM budget (SRAM + CCM, stack included), bytes")

find_package(Python3 COMPONENTS Interpreter REQUIRED)

# Common compile options of every target-side object (the C11 core included).
# -ffp-contract=off: no fused multiply-add contraction, so the FPU gives the same single-
# precision results as the host build (docs/firmware-target.md, "golden vectors").
set(LH_TARGET_COPTS -std=c11 -Os -g -Wall -Wextra -Wshadow -Wdouble-promotion
    -ffp-contract=off -fno-common)
set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)

file(GLOB LH_CORE_SOURCES CONFIGURE_DEPENDS ${LH_FW_DIR}/src/lh_*.c)
set(LH_LINKER_SCRIPT ${CMAKE_CURRENT_SOURCE_DIR}/stm32f407.ld)

# The portable core for one channel count (LH_MAX_CHANNELS changes the decoder state).
function(lh_core_library name max_channels)
  add_library(${name} OBJECT ${LH_CORE_SOURCES})
  target_include_directories(${name} PUBLIC ${LH_FW_DIR}/include)
  target_compile_options(${name} PRIVATE ${LH_TARGET_COPTS})
  target_compile_definitions(${name} PUBLIC LH_MAX_CHANNELS=${max_channels})
endfunction()

# Hardware-free target pieces (ring, edge pairing, uplink) and the startup code.
set(LH_PORTABLE_SOURCES src/lh_ring.c src/lh_edges.c src/lh_uplink.c)
set(LH_STARTUP_SOURCES src/startup.c)

# Post-build size report (size_report.py): per object and per section from the link map,
# totals for flash and RAM, and an optional budget check.
function(lh_size_report exe)
  cmake_parse_arguments(SR "" "FLASH_BUDGET;RAM_BUDGET" "" ${ARGN})
  set(budget)
  if(SR_FLASH_BUDGET)
    list(APPEND budget --flash-budget ${SR_FLASH_BUDGET} --ram-budget ${SR_RAM_BUDGET})
    if(LH_SIZE_ENFORCE)
      list(APPEND budget --enforce)
    endif()
  endif()
  add_custom_command(TARGET ${exe} POST_BUILD
    COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/size_report.py
            --size ${CMAKE_SIZE} --elf $<TARGET_FILE:${exe}> --map ${CMAKE_CURRENT_BINARY_DIR}/${exe}.map
            --out ${CMAKE_CURRENT_BINARY_DIR}/${exe}.size.txt ${budget}
    COMMAND ${CMAKE_OBJCOPY} -O binary $<TARGET_FILE:${exe}> ${CMAKE_CURRENT_BINARY_DIR}/${exe}.bin
    VERBATIM)
endfunction()

# lh_link_image(exe [LDSCRIPT file] link-options...)
function(lh_link_image exe)
  cmake_parse_arguments(L "" "LDSCRIPT" "" ${ARGN})
  if(NOT L_LDSCRIPT)
    set(L_LDSCRIPT ${LH_LINKER_SCRIPT})
  endif()
  set(ARGN ${L_UNPARSED_ARGUMENTS})
  target_link_options(${exe} PRIVATE -T${L_LDSCRIPT} -L${CMAKE_CURRENT_FUNCTION_LIST_DIR} -nostartfiles
                      -Wl,-Map=${CMAKE_CURRENT_BINARY_DIR}/${exe}.map ${ARGN})
  set_target_properties(${exe} PROPERTIES SUFFIX .elf
                        LINK_DEPENDS "${L_LDSCRIPT};${CMAKE_CURRENT_FUNCTION_LIST_DIR}/lh_sections.ld"
                        RUNTIME_OUTPUT_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
endfunction()

# ---- board images ---------------------------------------------------------------------
function(lh_board board channels)
  string(TOUPPER ${board} BOARD_UC)
  lh_core_library(lh_core_${board} ${channels})
  add_executable(${board}
    ${LH_STARTUP_SOURCES} ${LH_PORTABLE_SOURCES}
    src/clock.c src/capture.c src/main.c ${ARGN}
    $<TARGET_OBJECTS:lh_core_${board}>)
  target_include_directories(${board} PRIVATE include ${LH_FW_DIR}/include)
  target_compile_options(${board} PRIVATE ${LH_TARGET_COPTS})
  target_compile_definitions(${board} PRIVATE LH_BOARD_${BOARD_UC}=1 LH_MAX_CHANNELS=${channels}
    LH_ONBOARD_DECODE=$<BOOL:${LH_ONBOARD_DECODE}> LH_SEND_PULSES=$<BOOL:${LH_SEND_PULSES}>)
  lh_link_image(${board} --specs=nano.specs --specs=nosys.specs)
endfunction()

if("hardware_stack" IN_LIST LH_TARGET_BOARDS)
  lh_board(hardware_stack 3 src/uart_out.c)
  lh_size_report(hardware_stack)
endif()
if("core15" IN_LIST LH_TARGET_BOARDS)
  lh_board(core15 15 src/winc_bus.c src/winc_udp_stub.c src/udp_out.c)
  lh_size_report(core15 FLASH_BUDGET ${LH_CORE15_FLASH_BUDGET} RAM_BUDGET ${LH_CORE15_RAM_BUDGET})
endif()

# ---- qemu test images -----------------------------------------------------------------
if(LH_QEMU_TESTS)
  enable_testing()
  add_subdirectory(${LH_FW_DIR}/tests/target ${CMAKE_CURRENT_BINARY_DIR}/tests_target)
  # ctest (and the `qemu` test preset) looks in the top build directory.  firmware/
  # CMakeLists.txt calls enable_testing() only in its host branch, so CMake writes no
  # CTestTestfile.cmake there in a cross build; point one at this directory.  If the top
  # level ever enables testing itself, CMake's generated file takes over.
  if(NOT CMAKE_SOURCE_DIR STREQUAL CMAKE_CURRENT_SOURCE_DIR)
    file(RELATIVE_PATH lh_rel ${CMAKE_BINARY_DIR} ${CMAKE_CURRENT_BINARY_DIR})
    file(WRITE ${CMAKE_BINARY_DIR}/CTestTestfile.cmake
         "# written by firmware/target/CMakeLists.txt (cross build: see there)\nsubdirs(\"${lh_rel}\")\n")
  endif()
endif()
