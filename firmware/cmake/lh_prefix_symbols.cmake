# cmake -P: copy a static library with every symbol it defines renamed PREFIX<name>
# (references to them inside it follow; undefined symbols, libc's and the sanitizers',
# keep their names), so that two builds of the core link into one program.
#   -DNM=nm -DOBJCOPY=objcopy -DIN=lib.a -DOUT=libprefixed.a -DPREFIX=lhref_
execute_process(COMMAND ${NM} -g --defined-only ${IN} OUTPUT_VARIABLE syms RESULT_VARIABLE r)
if(r)
  message(FATAL_ERROR "${NM} failed on ${IN}")
endif()
string(REGEX MATCHALL "[0-9a-fA-F]+ [A-Za-z] [^\n]+" lines "${syms}")
set(map "")
foreach(l IN LISTS lines)
  string(REGEX REPLACE "^[0-9a-fA-F]+ [A-Za-z] " "" s "${l}")
  string(APPEND map "${s} ${PREFIX}${s}\n")
endforeach()
if(NOT map MATCHES "lh_decoder_push")
  message(FATAL_ERROR "no lh_decoder_push defined in ${IN}")
endif()
file(WRITE ${OUT}.syms "${map}")
execute_process(COMMAND ${OBJCOPY} --redefine-syms=${OUT}.syms ${IN} ${OUT} RESULT_VARIABLE r)
if(r)
  message(FATAL_ERROR "${OBJCOPY} failed on ${IN}")
endif()
