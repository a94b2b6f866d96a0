# firmware/ - the portable decoder core (lhcore), its host unit tests, and (later) the
# STM32 target build under target/ (only when LH_TARGET is set).
cmake_minimum_required(VERSION 3.20)
project(lhfirmware C)

set(CMAKE_C_STANDARD 11)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)

option(LH_SANITIZE "Build host code with -fsanitize=address,undefined" ON)
set(LH_WARNINGS -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Wdouble-promotion
                -Wstrict-prototypes -Wmissing-prototypes)

file(GLOB LH_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/lh_*.c)
add_library(lhcore STATIC ${LH_CORE_SOURCES})
target_include_directories(lhcore PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_compile_options(lhcore PRIVATE ${LH_WARNINGS} $<$<BOOL:${LH_WERROR}>:-Werror>)

if(LH_TARGET)
  # The board build (arm-none-eabi toolchain file, startup, HAL glue) lives in target/.
  add_subdirectory(target)
else()
  if(LH_SANITIZE)
    set(LH_SAN -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
    target_compile_options(lhcore PRIVATE ${LH_SAN})
  endif()
  enable_testing()
  foreach(t decoder ootx wire)
    add_executable(test_${t} tests/host/test_${t}.c)
    target_link_libraries(test_${t} PRIVATE lhcore m)
    target_compile_options(test_${t} PRIVATE -Wall -Wextra ${LH_SAN})
    target_link_options(test_${t} PRIVATE ${LH_SAN})
    add_test(NAME ${t} COMMAND test_${t})
  endforeach()
  # replay driver for the callgrind measurement (built without sanitizers: see DECODER.md)
  add_executable(bench_replay tests/host/bench_replay.c ${LH_CORE_SOURCES})
  target_include_directories(bench_replay PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_compile_options(bench_replay PRIVATE -O2 -g)
endif()
