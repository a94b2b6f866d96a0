# firmware/fuzz: libFuzzer targets over the portable core (host, clang).
#   cmake -S firmware/fuzz -B build/fuzz -G Ninja -DCMAKE_C_COMPILER=clang
#   cmake --build build/fuzz && ctest --test-dir build/fuzz      (30 s per target)
# or `cmake --workflow --preset fuzz` from firmware/.  Long runs: firmware/fuzz/run.sh.
cmake_minimum_required(VERSION 3.25)
project(lh_fuzz C)
enable_testing()

if(NOT CMAKE_C_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "libFuzzer needs clang: -DCMAKE_C_COMPILER=clang")
endif()
set(LH_FUZZ_SECONDS 30 CACHE STRING "seconds per target in the ctest run")
set(LH_FW_DIR ${CMAKE_CURRENT_SOURCE_DIR}/..)
file(GLOB LH_CORE_SOURCES CONFIGURE_DEPENDS ${LH_FW_DIR}/src/lh_*.c)
set(LH_SAN -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)

# The core gets coverage instrumentation and sanitizers but no libFuzzer main.
add_library(lh_core_fuzz STATIC ${LH_CORE_SOURCES})
target_include_directories(lh_core_fuzz PUBLIC ${LH_FW_DIR}/include)
target_compile_options(lh_core_fuzz PRIVATE -std=c11 -O1 -g -fno-omit-frame-pointer
                       -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined)

# The fast-path oracle's reference build (LH_REFERENCE_PATH=1, symbols lhref_*), same flags.
include(${LH_FW_DIR}/cmake/lh_reference_core.cmake)
lh_reference_core(lh_core_ref_fuzz SOURCES ${LH_CORE_SOURCES}
                  OPTIONS -std=c11 -O1 -g -fno-omit-frame-pointer
                          -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined)

foreach(t decoder reader diff)
  add_executable(fuzz_${t} fuzz_${t}.c)
  target_compile_options(fuzz_${t} PRIVATE -std=c11 -O1 -g -fno-omit-frame-pointer ${LH_SAN})
  target_link_options(fuzz_${t} PRIVATE ${LH_SAN})
  target_link_libraries(fuzz_${t} PRIVATE lh_core_fuzz m)
  set(corpus ${CMAKE_CURRENT_BINARY_DIR}/corpus_${t})
  file(MAKE_DIRECTORY ${corpus})
  set(seeds ${t})
  if(t STREQUAL "diff")
    target_sources(fuzz_diff PRIVATE ${LH_FW_DIR}/tests/host/lh_diff.c)
    target_include_directories(fuzz_diff PRIVATE ${LH_FW_DIR}/tests/host ${CMAKE_CURRENT_SOURCE_DIR})
    target_link_libraries(fuzz_diff PRIVATE lh_core_ref_fuzz)
    set(seeds decoder)   # the decoder's input format and corpus
  endif()
  add_test(NAME fuzz_${t}
           COMMAND fuzz_${t} -max_total_time=${LH_FUZZ_SECONDS} -print_final_stats=1
                   ${corpus} ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${seeds})
  set_tests_properties(fuzz_${t} PROPERTIES TIMEOUT 600 LABELS fuzz)
endforeach()
