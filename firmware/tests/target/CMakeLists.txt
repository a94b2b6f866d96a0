# firmware/tests/target: Cortex-M4 test images, run by ctest under
#   qemu-system-arm -M netduinoplus2 (an STM32F405: same core, flash and SRAM map as the F407)
# with semihosting for printf and the exit code.  Added by firmware/target/CMakeLists.txt
# when LH_QEMU_TESTS is on (the `qemu` preset).
find_program(LH_QEMU qemu-system-arm REQUIRED)
set(LH_TT_DIR ${CMAKE_CURRENT_SOURCE_DIR})

lh_core_library(lh_core_qemu 32) # the host build's channel count: same state, same results

add_library(lh_test_harness OBJECT ${LH_TT_DIR}/lh_test.c)
target_compile_options(lh_test_harness PRIVATE ${LH_TARGET_COPTS})

# lh_qemu_test(name SOURCES... [DEFINES ...] [INCLUDES ...] [COPTS ...] [CORE lib] [BIGRAM])
# BIGRAM: run on mps2-an386 (Cortex-M4F with 4 MiB RAM) instead of the netduinoplus2.
function(lh_qemu_test name)
  cmake_parse_arguments(T "BIGRAM" "CORE" "SOURCES;DEFINES;INCLUDES;COPTS" ${ARGN})
  if(T_BIGRAM)
    set(machine mps2-an386)
    set(ld LDSCRIPT ${LH_FW_DIR}/target/qemu_mps2_an386.ld)
  else()
    set(machine netduinoplus2)
    set(ld)
  endif()
  if(NOT T_CORE)
    set(T_CORE lh_core_qemu)
  endif()
  add_executable(${name} ${LH_FW_DIR}/target/${LH_STARTUP_SOURCES} ${T_SOURCES}
                 $<TARGET_OBJECTS:lh_test_harness> $<TARGET_OBJECTS:${T_CORE}>)
  target_include_directories(${name} PRIVATE ${LH_TT_DIR} ${LH_FW_DIR}/target/include
                             ${LH_FW_DIR}/include ${T_INCLUDES})
  target_compile_options(${name} PRIVATE ${LH_TARGET_COPTS} ${T_COPTS})
  target_compile_definitions(${name} PRIVATE LH_MAX_CHANNELS=32 ${T_DEFINES})
  lh_link_image(${name} ${ld} --specs=rdimon.specs -Wl,--defsym=lh_stack_size=16384)
  add_test(NAME qemu_${name}
           COMMAND ${LH_QEMU} -M ${machine} -nographic -monitor none -serial null
                   -semihosting-config enable=on,target=native -kernel $<TARGET_FILE:${name}>)
  set_tests_properties(qemu_${name} PROPERTIES TIMEOUT 120 LABELS qemu)
endfunction()

lh_qemu_test(test_ring SOURCES ${LH_TT_DIR}/test_ring.c
             ${LH_FW_DIR}/target/src/lh_ring.c ${LH_FW_DIR}/target/src/lh_edges.c)
lh_qemu_test(test_uplink SOURCES ${LH_TT_DIR}/test_uplink.c
             ${LH_FW_DIR}/target/src/lh_ring.c ${LH_FW_DIR}/target/src/lh_uplink.c
             DEFINES LH_ONBOARD_DECODE=0)

# Golden vectors: every committed golden_*.h gets an image (host decoder output vs target).
file(GLOB LH_GOLDEN_HEADERS CONFIGURE_DEPENDS ${LH_TT_DIR}/golden_*.h)
foreach(h ${LH_GOLDEN_HEADERS})
  get_filename_component(stem ${h} NAME_WE)
  lh_qemu_test(test_${stem} SOURCES ${LH_TT_DIR}/test_golden.c
               ${LH_FW_DIR}/target/src/lh_ring.c ${LH_FW_DIR}/target/src/lh_uplink.c
               DEFINES GOLDEN_HEADER="${stem}.h" LH_ONBOARD_DECODE=0)
endforeach()

# The same with fused multiply-add contraction allowed (GCC's default outside ISO C mode):
# the Cortex-M4 FPU then fuses a*b+c (VFMA.F32) where x86-64 rounds twice, so angles may
# differ in the last bits.  This image reports how far; it passes within 2 ulp.
add_library(lh_core_qemu_fpfast OBJECT ${LH_CORE_SOURCES})
target_include_directories(lh_core_qemu_fpfast PUBLIC ${LH_FW_DIR}/include)
target_compile_options(lh_core_qemu_fpfast PRIVATE ${LH_TARGET_COPTS} -ffp-contract=fast)
target_compile_definitions(lh_core_qemu_fpfast PUBLIC LH_MAX_CHANNELS=32)
if(LH_GOLDEN_HEADERS)
  list(GET LH_GOLDEN_HEADERS 0 h)
  get_filename_component(stem ${h} NAME_WE)
  lh_qemu_test(test_${stem}_fpfast SOURCES ${LH_TT_DIR}/test_golden.c
               ${LH_FW_DIR}/target/src/lh_ring.c ${LH_FW_DIR}/target/src/lh_uplink.c
               CORE lh_core_qemu_fpfast COPTS -ffp-contract=fast
               DEFINES GOLDEN_HEADER="${stem}.h" LH_ONBOARD_DECODE=0 LH_GOLDEN_MAX_ULP=2)
endif()

# The core engineer's host unit tests (firmware/tests/host/test_*.c), unchanged, as
# Cortex-M4 images: they use only printf/fprintf and a return code, which semihosting
# carries (lh_pre_main opens the console, lh_after_main exits with main's result).
# bench_replay.c reads a file and is a host tool, not a test: left out.  They run on the
# mps2-an386 machine (same Cortex-M4F core and FPU) because test_decoder keeps 512 frames
# (~560 KB) and test_wire a 200 KB stream in static buffers, more than an STM32F4 has.
# lh_host_rand.c gives them the host's rand() sequence (see there).
file(GLOB LH_HOST_TESTS CONFIGURE_DEPENDS ${LH_FW_DIR}/tests/host/test_*.c)
foreach(src ${LH_HOST_TESTS})
  get_filename_component(stem ${src} NAME_WE)
  lh_qemu_test(host_${stem} SOURCES ${src} ${LH_TT_DIR}/lh_host_rand.c
               INCLUDES ${LH_FW_DIR}/tests/host BIGRAM)
  target_link_libraries(host_${stem} PRIVATE m)
endforeach()
