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
  foreach(t decoder ootx wire rate)
    add_executable(test_${t} tests/host/test_${t}.c)
    target_include_directories(test_${t} PRIVATE tests/target)   # golden vectors
    target_link_libraries(test_${t} PRIVATE lhcore m)
    target_compile_options(test_${t} PRIVATE -Wall -Wextra ${LH_SAN})
    target_link_options(test_${t} PRIVATE ${LH_SAN})
    add_test(NAME ${t} COMMAND test_${t})
  endforeach()
  # The fast-path oracle (tests/host/lh_diff.h): the core against its reference build
  # (LH_REFERENCE_PATH=1) over the fuzz corpus and regressions, the golden vectors and the
  # real capture.
  include(cmake/lh_reference_core.cmake)
  lh_reference_core(lhcore_ref SOURCES ${LH_CORE_SOURCES} OPTIONS ${LH_WARNINGS} ${LH_SAN})
  set(LH_DIFF_SOURCES tests/host/diff_replay.c tests/host/lh_diff.c)
  function(lh_diff_exe name)
    add_executable(${name} ${LH_DIFF_SOURCES})
    target_include_directories(${name} PRIVATE tests/host tests/target fuzz)
    target_compile_options(${name} PRIVATE ${LH_WARNINGS} ${LH_SAN})
    target_link_options(${name} PRIVATE ${LH_SAN})
    target_link_libraries(${name} PRIVATE lhcore lhcore_ref m)
  endfunction()
  lh_diff_exe(diff_replay)
  file(GLOB LH_DECODER_REGRESSIONS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/regressions/decoder*)
  add_test(NAME oracle_corpus COMMAND diff_replay corpus
           ${CMAKE_CURRENT_SOURCE_DIR}/fuzz/corpus/decoder ${LH_DECODER_REGRESSIONS})
  file(GLOB LH_GOLDEN_HEADERS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/tests/target/golden_*.h)
  foreach(h ${LH_GOLDEN_HEADERS})
    get_filename_component(stem ${h} NAME_WE)
    lh_diff_exe(diff_${stem})
    target_compile_definitions(diff_${stem} PRIVATE GOLDEN_HEADER="${stem}.h")
    add_test(NAME oracle_${stem} COMMAND diff_${stem})
  endforeach()
  find_package(Python3 COMPONENTS Interpreter)
  set(LH_REC ${CMAKE_CURRENT_SOURCE_DIR}/../../shared/data/libsurvive-lh1/hmd.rec.gz)
  add_test(NAME oracle_capture
           COMMAND ${CMAKE_COMMAND} -DREC=${LH_REC} -DPYTHON=${Python3_EXECUTABLE}
                   -DSRC=${CMAKE_CURRENT_SOURCE_DIR} -DOUT=${CMAKE_CURRENT_BINARY_DIR}/hmd_pulses.bin
                   -DREPLAY=$<TARGET_FILE:diff_replay>
                   -P ${CMAKE_CURRENT_SOURCE_DIR}/tests/host/diff_capture.cmake)
  set_tests_properties(oracle_capture PROPERTIES SKIP_REGULAR_EXPRESSION "SKIP:")
  # replay driver for the callgrind measurement (built without sanitizers: see DECODER.md)
  add_executable(bench_replay tests/host/bench_replay.c ${LH_CORE_SOURCES})
  target_include_directories(bench_replay PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_compile_options(bench_replay PRIVATE -O2 -g)
endif()
