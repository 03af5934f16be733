name: unconditional
condition: none
